"""Plastic fundamental forms from per-face plastic DoFs (paper Sec. 3.1.1, 3.2.2; docs/design.md §3).

Per face t: ``p_t = (s_t, θ_t)``. ``U_t = [[s0, s1], [s1, s2]]`` is a pure stretch in the face's
orthonormal frame ``B_t``; in canonical coordinates it acts as ``S = M⁻¹ U M`` (``M = Bᵀ D``).
``R_t = exp([θ_t]x)`` rotates the face.

    ā = Sᵀ a S = Mᵀ U² M                                             (Eq. 14)
    n̄_e = normalize(R_t N_t + R_u N_u)       (boundary: R_t N_t)
    B̂_αβ = 2 (n̄_0 − n̄_α) · R_t (X_0 − X_β)                          (Eq. 15, literal)
    b̄ = sym(Sᵀ B̂ S)

Derivatives are w.r.t. the 15 plastic DoFs a face's forms depend on:
``[s_t (3), θ_t (3), θ_u0 (3), θ_u1 (3), θ_u2 (3)]`` (neighbors across edges 0, 1, 2).
"""

import threading

import numpy as np

from .forms import SYM_BASIS, face_normals, orthonormal_frames
from .linalg import left_jacobian, rodrigues, skew, sym2_inverse

IDENTITY_S = np.array([1.0, 0.0, 1.0])
N_LOCAL = 15


def identity_plasticity(m):
    """p0: identity stretch, zero rotation; shape (m, 6) = [s (3), θ (3)]."""
    p = np.zeros((m, 6))
    p[:, :3] = IDENTITY_S
    return p


def _sym(A):
    return 0.5 * (A + np.swapaxes(A, -1, -2))


class RestGeometry:
    """What the plastic forms need from the rest mesh, computed once per rest shape."""

    def __init__(self, X, faces, neighbors):
        self.faces = faces
        self.neighbors = neighbors
        self.boundary = neighbors < 0
        p = X[faces]
        self.N = face_normals(X, faces)
        self.area = 0.5 * np.linalg.norm(self.N, axis=1)
        self.B, self.M = orthonormal_frames(X, faces)
        self.Minv, _ = sym2_inverse(self.M)
        # Edge vectors X0 - X1 and X0 - X2 (columns of Eq. 15), (m, 3, 2)
        self.edges = np.stack([p[:, 0] - p[:, 1], p[:, 0] - p[:, 2]], axis=2)


class PlasticForms:
    """ā, b̄ (m, 2, 2) for plasticity p (m, 6); their derivatives ``dabar``, ``dbbar``
    (m, 15, 2, 2) are computed on first use (only B needs them: a trial equilibrium that fails,
    or a final state the next solve never asks for, does not)."""

    def __init__(self, rest, p):
        self.rest, self.p = rest, p
        s, theta = p[:, :3], p[:, 3:]
        M, Minv = rest.M, rest.Minv
        self._U = U = np.einsum("mc,cij->mij", s, SYM_BASIS)
        self._S = S = Minv @ U @ M
        self.abar = np.swapaxes(M, 1, 2) @ U @ U @ M

        R = rodrigues(theta)
        self._RN = RN = np.einsum("mij,mj->mi", R, rest.N)
        self._nb = nb = np.where(rest.boundary, np.arange(len(p))[:, None], rest.neighbors)
        mbar = RN[:, None, :] + RN[nb] * (~rest.boundary)[..., None]     # (m, 3 edges, 3)
        self._length = length = np.linalg.norm(mbar, axis=2)
        self._nbar = nbar = mbar / length[..., None]
        self._eps = eps = R @ rest.edges                                  # (m, 3, 2)
        self._dn = dn = np.stack([nbar[:, 0] - nbar[:, 1], nbar[:, 0] - nbar[:, 2]], axis=2)  # (m, 3, 2)
        self._Bhat = Bhat = 2 * np.swapaxes(dn, 1, 2) @ eps
        self.bbar = _sym(np.swapaxes(S, 1, 2) @ Bhat @ S)
        self._derivatives = None
        self._lock = threading.Lock()    # B's element blocks ask from several threads

    @property
    def dabar(self):
        return self._derived()[0]

    @property
    def dbbar(self):
        return self._derived()[1]

    def _derived(self):
        with self._lock:
            if self._derivatives is None:
                self._derivatives = self._compute_derivatives()
            return self._derivatives

    def _compute_derivatives(self):
        rest, p = self.rest, self.p
        theta, M, Minv = p[:, 3:], rest.M, rest.Minv
        U, S, RN, nb, nbar, length = self._U, self._S, self._RN, self._nb, self._nbar, self._length
        eps, dn, Bhat = self._eps, self._dn, self._Bhat
        St = np.swapaxes(S, 1, 2)
        m = len(p)
        dabar = np.zeros((m, N_LOCAL, 2, 2))
        dbbar = np.zeros((m, N_LOCAL, 2, 2))
        # Each block below is one batched product over (m, directions, 2, 2): few numpy calls.
        Mt, F = np.swapaxes(M, 1, 2)[:, None], SYM_BASIS[None]
        U4, M4, S4, St4, Bhat4 = U[:, None], M[:, None], S[:, None], St[:, None], Bhat[:, None]
        dabar[:, :3] = Mt @ (F @ U4 + U4 @ F) @ M4
        dS = Minv[:, None] @ F @ M4
        dbbar[:, :3] = _sym(np.swapaxes(dS, -1, -2) @ Bhat4 @ S4 + St4 @ Bhat4 @ dS)

        # Rotations: d(R v)/dθ = -[R v]x J_l(θ); dn̄ = (I - n̄n̄ᵀ)/|m̄| dm̄.
        Jl = left_jacobian(theta)
        proj = (np.eye(3) - nbar[..., :, None] * nbar[..., None, :]) / length[..., None, None]
        dRN = -skew(RN) @ Jl                                              # (m, 3, 3)
        dn_own = np.moveaxis(proj @ dRN[:, None], 3, 1)                   # (m, 3 θ, 3 edges, 3)
        dn_nbr = np.moveaxis(proj @ dRN[nb] * (~rest.boundary)[..., None, None], 3, 1)
        deps = np.moveaxis(-skew(np.swapaxes(eps, 1, 2)) @ Jl[:, None], 3, 1)  # (m, 3 θ, 2 cols, 3)
        eps4, dnt4 = eps[:, None], np.swapaxes(dn, 1, 2)[:, None]

        # Own θ moves every n̄_e and ε: dB̂ = 2 (d dnᵀ ε + dnᵀ dε), columns (n̄0 − n̄1, n̄0 − n̄2).
        ddn = np.stack([dn_own[:, :, 0] - dn_own[:, :, 1], dn_own[:, :, 0] - dn_own[:, :, 2]], axis=-1)
        dBhat = 2 * (np.swapaxes(ddn, -1, -2) @ eps4 + dnt4 @ np.swapaxes(deps, -1, -2))
        dbbar[:, 3:6] = _sym(St4 @ dBhat @ S4)
        # θ of the neighbor across edge e moves only n̄_e: dB̂ = 2 s_e ⊗ (εᵀ dn̄_e), with columns
        # s_e = (δ_e0 − δ_e1, δ_e0 − δ_e2), so Sᵀ dB̂ S = 2 (Sᵀ s_e) ⊗ (Sᵀ εᵀ dn̄_e).
        sign = np.array([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
        u = np.einsum("mji,ej->mei", S, sign)                             # (m, 3 edges, 2)
        v = np.einsum("mba,mkb,mcek->meca", S, eps, dn_nbr, optimize=True)  # (m, 3 edges, 3 θ, 2)
        dbbar[:, 6:] = _sym(2 * u[:, :, None, :, None] * v[:, :, :, None, :]).reshape(m, 9, 2, 2)
        return dabar, dbbar
