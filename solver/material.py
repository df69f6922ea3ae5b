"""St.Venant–Kirchhoff thin-shell material (paper Eqs. 6–8, 13; docs/design.md §4), per face.

    W = √det ā · [ h/8 Ψ(ā⁻¹(ã − ā)) + h³/24 Ψ(ā⁻¹(b̃ − b̄)) ],   Ψ(M) = c1/2 tr(M)² + c2 tr(M²)

The material only sees 2x2 forms: ``ã`` through alpha (3 entries, :data:`SYM_BASIS`) and ``b̃``
through the mid-edge scalars II (:data:`II_BASIS`). How those are built from positions is the
formulation's business (``forms.py``). Young's modulus is 1: it scales the energy and drops out of
the equilibrium shape.
"""

import numpy as np

from .forms import II_BASIS, SYM_BASIS
from .linalg import sym2_inverse


def lame(poisson):
    """c1 = Eν/(1-ν²), c2 = E/(2(1+ν)) with E = 1 (Eq. 8)."""
    return poisson / (1 - poisson ** 2), 1 / (2 * (1 + poisson))


def _inner(G, basis):
    """<G, basis_c> = tr(G basis_c) for symmetric G: (m, 2, 2) x (3, 2, 2) -> (m, 3)."""
    return np.einsum("mij,cij->mc", G, basis)


def _trace_weights(basis):
    """W (16, 9) with W[(i, j, k, l), (c, d)] = (basis_c)_jk (basis_d)_li (see StVKFaces._quadratic)."""
    return np.einsum("cjk,dli->ijklcd", basis, basis).reshape(16, 9)


_SYM_TRACES, _II_TRACES = _trace_weights(SYM_BASIS), _trace_weights(II_BASIS)


def _tr(X):
    return X[..., 0, 0] + X[..., 1, 1]


class StVK:
    """The material of thickness h and Poisson ratio ν; :meth:`evaluate` gives its values on faces."""

    def __init__(self, thickness, poisson):
        self.ka, self.kb = thickness / 8, thickness ** 3 / 24
        self.c1, self.c2 = lame(poisson)

    def evaluate(self, alpha, II, abar, bbar, order=2):
        """:class:`StVKFaces` at forms alpha, II (m, 3) and plastic forms ā, b̄ (m, 2, 2), up to
        derivatives of ``order``: a new object, so blocks of faces may be evaluated in parallel."""
        return StVKFaces(self, alpha, II, abar, bbar, order)


class StVKFaces:
    """Energy, gradient and Hessian w.r.t. (alpha, II), and mixed derivatives w.r.t. (ā, b̄).

    Shapes: ``W`` (m,), ``g_alpha``/``g_II`` (m, 3), ``H_alpha``/``H_II`` (m, 3, 3); alpha and II
    do not couple. ``mixed()`` gives ``d g / d ā_c`` and ``d g_II / d b̄_c`` (m, 3, 3), with the
    last index the direction ``SYM_BASIS[c]``.
    """

    def __init__(self, law, alpha, II, abar, bbar, order):
        self.ka, self.kb, self.c1, self.c2 = law.ka, law.kb, law.c1, law.c2
        c1, c2 = self.c1, self.c2
        A, det = sym2_inverse(abar)
        if np.any(det <= 0):
            raise FloatingPointError("plastic first form is not positive definite")
        self.A, self.sd = A, np.sqrt(det)
        sd = self.sd[:, None, None]
        self.atil = np.einsum("mc,cij->mij", alpha, SYM_BASIS)
        self.da = self.atil - abar
        self.db = np.einsum("me,eij->mij", II, II_BASIS) - bbar
        Ma, Mb = A @ self.da, A @ self.db
        self.trMa, self.trMb = _tr(Ma), _tr(Mb)
        psi_a = c1 / 2 * self.trMa ** 2 + c2 * _tr(Ma @ Ma)
        psi_b = c1 / 2 * self.trMb ** 2 + c2 * _tr(Mb @ Mb)
        self.W = self.sd * (self.ka * psi_a + self.kb * psi_b)
        if order == 0:
            return
        self.AdaA, self.AdbA = A @ self.da @ A, A @ self.db @ A
        self.Ga = sd * self.ka * (c1 * self.trMa[:, None, None] * A + 2 * c2 * self.AdaA)
        self.Gb = sd * self.kb * (c1 * self.trMb[:, None, None] * A + 2 * c2 * self.AdbA)
        self.g_alpha = _inner(self.Ga, SYM_BASIS)
        self.g_II = _inner(self.Gb, II_BASIS)
        if order == 1:
            return
        self.H_alpha = self._quadratic(SYM_BASIS, _SYM_TRACES, self.ka)
        self.H_II = self._quadratic(II_BASIS, _II_TRACES, self.kb)

    def _quadratic(self, basis, traces, k):
        """Hessian of sd·k·Ψ(A X) in X = Σ x_c basis_c: c1 <A,Bc><A,Bd> + 2 c2 tr(A Bc A Bd).

        tr(A Bc A Bd) = Σ A_ij A_kl (Bc)_jk (Bd)_li: the products A_ij A_kl (m, 16) times a
        constant (16, 9) matrix ``traces`` of the basis, one GEMM instead of m small products."""
        m, A = len(self.A), self.A
        trA = _inner(A, basis)                                   # (m, 3)
        AA = (A.reshape(m, 4, 1) * A.reshape(m, 1, 4)).reshape(m, 16)
        tr2 = (AA @ traces).reshape(m, 3, 3)
        return (self.sd * k)[:, None, None] * (self.c1 * trA[:, :, None] * trA[:, None, :] + 2 * self.c2 * tr2)

    def mixed(self):
        """(dg_alpha/dā, dg_II/dā, dg_II/db̄), each (m, 3 outputs, 3 directions)."""
        c1, c2, A = self.c1, self.c2, self.A
        sd = self.sd[:, None, None]
        out_a, out_ba, out_bb = (np.zeros((len(A), 3, 3)) for _ in range(3))
        for c in range(3):
            F = SYM_BASIS[c]
            AFA = A @ F @ A
            half_tr = 0.5 * _tr(A @ F)[:, None, None]
            tr_a = -_tr(AFA @ self.atil)[:, None, None]
            tr_b = -_tr(AFA @ self.db)[:, None, None]
            ta, tb = self.trMa[:, None, None], self.trMb[:, None, None]
            dGa = half_tr * self.Ga + sd * self.ka * (
                c1 * (tr_a * A - ta * AFA) - 2 * c2 * (AFA @ self.da @ A + AFA + self.AdaA @ F @ A))
            dGb = half_tr * self.Gb + sd * self.kb * (
                c1 * (tr_b * A - tb * AFA) - 2 * c2 * (AFA @ self.db @ A + self.AdbA @ F @ A))
            dGbb = sd * self.kb * (-c1 * _tr(A @ F)[:, None, None] * A - 2 * c2 * AFA)
            out_a[:, :, c] = _inner(dGa, SYM_BASIS)
            out_ba[:, :, c] = _inner(dGb, II_BASIS)
            out_bb[:, :, c] = _inner(dGbb, II_BASIS)
        return out_a, out_ba, out_bb
