"""Plastic fundamental forms from per-face plastic DoFs (paper Sec. 3.1.1, 3.2.2; DESIGN §3).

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
    """ā, b̄ (m, 2, 2) for plasticity p (m, 6) and, optionally, their derivatives (m, 15, 2, 2)."""

    def __init__(self, rest, p, derivatives=True):
        s, theta = p[:, :3], p[:, 3:]
        M, Minv = rest.M, rest.Minv
        U = np.einsum("mc,cij->mij", s, SYM_BASIS)
        S = Minv @ U @ M
        self.abar = np.swapaxes(M, 1, 2) @ U @ U @ M

        R = rodrigues(theta)
        RN = np.einsum("mij,mj->mi", R, rest.N)
        nb = np.where(rest.boundary, np.arange(len(p))[:, None], rest.neighbors)
        mbar = RN[:, None, :] + RN[nb] * (~rest.boundary)[..., None]     # (m, 3 edges, 3)
        length = np.linalg.norm(mbar, axis=2)
        nbar = mbar / length[..., None]
        eps = R @ rest.edges                                              # (m, 3, 2)
        dn = np.stack([nbar[:, 0] - nbar[:, 1], nbar[:, 0] - nbar[:, 2]], axis=2)  # (m, 3, 2)
        Bhat = 2 * np.swapaxes(dn, 1, 2) @ eps
        St = np.swapaxes(S, 1, 2)
        self.bbar = _sym(St @ Bhat @ S)
        if not derivatives:
            return

        m = len(p)
        self.dabar = np.zeros((m, N_LOCAL, 2, 2))
        self.dbbar = np.zeros((m, N_LOCAL, 2, 2))
        Mt = np.swapaxes(M, 1, 2)
        for c in range(3):
            F = SYM_BASIS[c]
            self.dabar[:, c] = Mt @ (F @ U + U @ F) @ M
            dS = Minv @ F @ M
            self.dbbar[:, c] = _sym(np.swapaxes(dS, 1, 2) @ Bhat @ S + St @ Bhat @ dS)

        # Rotations: d(R v)/dθ = -[R v]x J_l(θ); dn̄ = (I - n̄n̄ᵀ)/|m̄| dm̄.
        Jl = left_jacobian(theta)
        proj = (np.eye(3) - nbar[..., :, None] * nbar[..., None, :]) / length[..., None, None]
        dRN = -skew(RN) @ Jl                                              # (m, 3, 3)
        dn_own = proj @ dRN[:, None]                                      # (m, 3 edges, 3, 3)
        dn_nbr = proj @ dRN[nb] * (~rest.boundary)[..., None, None]
        deps = -skew(np.swapaxes(eps, 1, 2)) @ Jl[:, None]                # (m, 2 cols, 3, 3)

        def dBhat(ddn, deps_cols):
            """2 (d dnᵀ ε + dnᵀ dε) for one direction: ddn (m, 3, 2), deps_cols (m, 3, 2)."""
            return 2 * (np.swapaxes(ddn, 1, 2) @ eps + np.swapaxes(dn, 1, 2) @ deps_cols)

        zero = np.zeros((m, 3, 2))
        for c in range(3):
            d0, d1, d2 = dn_own[:, 0, :, c], dn_own[:, 1, :, c], dn_own[:, 2, :, c]
            ddn = np.stack([d0 - d1, d0 - d2], axis=2)
            de = np.stack([deps[:, 0, :, c], deps[:, 1, :, c]], axis=2)
            self.dbbar[:, 3 + c] = _sym(St @ dBhat(ddn, de) @ S)
        for e in range(3):
            # θ of the neighbor across edge e moves only n̄_e: rows with (δ_e0 - δ_eα).
            sign = np.array([1.0 if e == 0 else 0.0, 1.0 if e == 0 else 0.0])
            sign -= np.array([1.0 if e == 1 else 0.0, 1.0 if e == 2 else 0.0])
            for c in range(3):
                ddn = dn_nbr[:, e, :, c][:, :, None] * sign
                self.dbbar[:, 6 + 3 * e + c] = _sym(St @ dBhat(ddn, zero) @ S)
