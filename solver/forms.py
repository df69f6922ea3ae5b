"""Discrete fundamental forms of the current mesh and their derivatives (paper Sec. 3.2.1).

Triangle ``t = (x0, x1, x2)`` with flap vertices ``o_e`` across the edge opposite ``x_e``.
Its 18-coordinate stencil is ``[x0, x1, x2, o0, o1, o2]`` (docs/design.md §2).

First form (Eq. 11) as the 3-vector ``alpha = (e1·e1, e1·e2, e2·e2)``, ``e1 = x1 - x0``,
``e2 = x2 - x0``. Second form (Eq. 12) through the three mid-edge scalars
``II_e = q_e · n_e``, ``q_e = x_{e+1} + x_{e+2} - 2 x_e``, ``n_e = normalize(N_t + N_u)``:
``b = -[[II0 + II1, II0], [II0, II0 + II2]]`` (:data:`II_BASIS`).
"""

import numpy as np

from .linalg import cross, normalize, skew

# Symmetric 2x2 matrix <-> 3-vector (X00, X01, X11): X = sum_c x_c SYM_BASIS[c].
SYM_BASIS = np.array([[[1.0, 0.0], [0.0, 0.0]],
                      [[0.0, 1.0], [1.0, 0.0]],
                      [[0.0, 0.0], [0.0, 1.0]]])
# b = sum_e II_e II_BASIS[e].
II_BASIS = -np.array([[[1.0, 1.0], [1.0, 1.0]],
                      [[1.0, 0.0], [0.0, 0.0]],
                      [[0.0, 0.0], [0.0, 1.0]]])

# Hessians of alpha_c w.r.t. (x0, x1, x2), per coordinate (the full 9x9 is kron(., I3)).
_ALPHA_HESS = np.array([[[2, -2, 0], [-2, 2, 0], [0, 0, 0]],
                        [[2, -1, -1], [-1, 0, 1], [-1, 1, 0]],
                        [[2, 0, -2], [0, 0, 0], [-2, 0, 2]]], dtype=float)

# q_e as a combination of (x0, x1, x2, o_e).
_Q_COEF = np.array([[-2.0, 1.0, 1.0, 0.0],
                    [1.0, -2.0, 1.0, 0.0],
                    [1.0, 1.0, -2.0, 0.0]])


def sym_to_mat(v):
    """(..., 3) symmetric 3-vectors -> (..., 2, 2) matrices."""
    return np.einsum("...c,cij->...ij", v, SYM_BASIS)


def mat_to_sym(M):
    """(..., 2, 2) -> (..., 3) taking (M00, M01, M11)."""
    return np.stack([M[..., 0, 0], M[..., 0, 1], M[..., 1, 1]], axis=-1)


def face_normals(x, faces):
    """Unnormalized (area-weighted) normals ``(x1 - x0) x (x2 - x0)``, shape (m, 3)."""
    p = x[faces]
    return cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def first_form(x, faces):
    """alpha (m, 3) and its Jacobian w.r.t. (x0, x1, x2): (m, 3, 9)."""
    p = x[faces]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    alpha = np.stack([(e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)], axis=1)
    J = np.zeros((len(faces), 3, 9))
    J[:, 0, 0:3], J[:, 0, 3:6] = -2 * e1, 2 * e1
    J[:, 1, 0:3], J[:, 1, 3:6], J[:, 1, 6:9] = -(e1 + e2), e2, e1
    J[:, 2, 0:3], J[:, 2, 6:9] = -2 * e2, 2 * e2
    return alpha, J


def first_form_hessian(g):
    """sum_c g_c ∇²alpha_c for per-face weights g (m, 3): (m, 9, 9)."""
    H3 = np.einsum("mc,cij->mij", g, _ALPHA_HESS)
    return (H3[:, :, None, :, None] * np.eye(3)[None, None, :, None, :]).reshape(len(g), 9, 9)


def _normal_jacobians(a, b, c):
    """d/d(a, b, c) of N = (b - a) x (c - a): three (m, 3, 3) blocks."""
    return skew(c - b), skew(a - c), skew(b - a)


def mid_edge_scalars(x, faces, opposite):
    """II (m, 3) without derivatives (for the energy alone): ``II_e = q_e · n_e``."""
    p = x[faces]
    o = x[np.where(opposite < 0, faces, opposite)]
    Nt = cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    II = np.empty((len(faces), 3))
    for e in range(3):
        a, b = p[:, (e + 2) % 3], p[:, (e + 1) % 3]
        n = normalize(Nt + cross(b - a, o[:, e] - a) * (opposite[:, e] >= 0)[:, None])
        II[:, e] = (n * (a + b - 2 * p[:, e])).sum(1)
    return II


class SecondForm:
    """Mid-edge scalars II_e of the current mesh and their derivatives on the flap stencil.

    ``grad`` (m, 3, 12) is w.r.t. the local stencil ``(x0, x1, x2, o_e)`` of each edge e;
    boundary edges have zero ``o_e`` derivatives. :meth:`hessian` sums weighted Hessians.
    """

    def __init__(self, x, faces, opposite):
        m = len(faces)
        boundary = opposite < 0
        p = x[faces]                                     # (m, 3, 3)
        o = x[np.where(boundary, faces, opposite)]       # dummy vertex on the boundary
        Nt = cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        dNt = _normal_jacobians(p[:, 0], p[:, 1], p[:, 2])
        self.II = np.zeros((m, 3))
        self.grad = np.zeros((m, 3, 12))
        self._edges = []                                 # what hessian() needs, per edge
        for e in range(3):
            e1, e2 = (e + 1) % 3, (e + 2) % 3
            a, b, c = p[:, e2], p[:, e1], o[:, e]        # neighbor face, same orientation
            Nu = cross(b - a, c - a)
            inner = ~boundary[:, e]
            mvec = Nt + Nu * inner[:, None]
            # Jm: (m, 3, 12) = dm/d(x0, x1, x2, o)
            Jm = np.zeros((m, 3, 4, 3))
            for v in range(3):
                Jm[:, :, v] = dNt[v]
            dNu = _normal_jacobians(a, b, c)
            w = inner[:, None, None]
            Jm[:, :, e2] += dNu[0] * w
            Jm[:, :, e1] += dNu[1] * w
            Jm[:, :, 3] += dNu[2] * w
            Jm = Jm.reshape(m, 3, 12)
            q = np.einsum("v,mvk->mk", _Q_COEF[e, :3], p)
            length = np.linalg.norm(mvec, axis=1)
            n = mvec / length[:, None]
            nq = (n * q).sum(1)
            self.II[:, e] = nq
            v = (q - n * nq[:, None]) / length[:, None]  # dII/dm
            Jq = np.kron(_Q_COEF[e], np.eye(3))          # (3, 12)
            self.grad[:, e] = n @ Jq + np.einsum("mk,mkj->mj", v, Jm)
            self._edges.append((q, n, nq, length, v, Jm, inner))

    def hessian(self, weights):
        """Σ_e w_e ∇²II_e for per-edge weights (m, 3), on the flap stencil
        ``(x0, x1, x2, o0, o1, o2)``: (m, 18, 18).

        Per edge, ∇²II = Jqᵀ P Jm + Jmᵀ P Jq + Jmᵀ Hm Jm + v·∇²m. It is built as A + Aᵀ with
        A = Σ_e (½ Jmᵀ Hm Jm + Jqᵀ P Jm) + one of each ±[v]x pair, weighted before the products
        and with few passes over (m, 18, 18) arrays: the Newton step's assembly is mostly this."""
        m = len(weights)
        eye = np.eye(3)
        J = np.zeros((m, 3, 3, 18))                          # Jm of every edge on the flap stencil
        HJ = np.empty((m, 3, 3, 18))
        PJ = np.empty((3, m, 3, 18))                         # P_e J_e per edge
        S = np.zeros((m, 3, 3))                              # Σ_e [w_e v_e]x
        Su = []
        for e, (q, n, nq, length, v, Jm, inner) in enumerate(self._edges):
            o = 3 + e                                        # slot of the opposite vertex
            w = weights[:, e]
            J[:, e, :, :9], J[:, e, :, 3 * o:3 * o + 3] = Jm[:, :, :9], Jm[:, :, 9:]
            nn = n[:, :, None] * n[:, None, :]
            P = (eye - nn) * (w / length)[:, None, None]
            Hm = (-(q[:, :, None] * n[:, None, :] + n[:, :, None] * q[:, None, :])
                  - nq[:, None, None] * eye + 3 * nq[:, None, None] * nn) * (0.5 * w / length ** 2)[:, None, None]
            HJ[:, e] = Hm @ J[:, e]
            PJ[e] = P @ J[:, e]
            Se = skew(w[:, None] * v)
            S += Se
            Su.append(Se * inner[:, None, None])
        A = np.swapaxes(J.reshape(m, 9, 18), 1, 2) @ HJ.reshape(m, 9, 18)
        # Jqᵀ P Jm with Jq = kron(q coefficients, I3): row block k gets Σ_e coef_ek P_e J_e.
        PJ = (_Q_COEF[:, :3].T @ PJ.reshape(3, -1)).reshape(3, m, 3, 18)
        A.reshape(m, 6, 3, 18)[:, :3] += np.moveaxis(PJ, 0, 1)
        # v·∇²N: -[v]x on the edges (a, b), (b, c), (c, a) of the own face (x0, x1, x2) and of
        # each neighbor (x_{e+2}, x_{e+1}, o_e); +[v]x on the transposes comes with Aᵀ. The
        # neighbor's (x_{e+2}, x_{e+1}) block is the own face's (x_{e+1}, x_{e+2}) transposed.
        blocks = A.reshape(m, 6, 3, 6, 3)
        for e in range(3):
            e1, e2, o = (e + 1) % 3, (e + 2) % 3, 3 + e
            blocks[:, e1, :, e2, :] += Su[e] - S
            blocks[:, e1, :, o, :] -= Su[e]
            blocks[:, e2, :, o, :] += Su[e]                  # -Su on (o, e2), transposed
        return A + A.transpose(0, 2, 1)

    @property
    def b(self):
        """Second fundamental form (m, 2, 2)."""
        return np.einsum("me,eij->mij", self.II, II_BASIS)


def stencil_slots(e):
    """Positions of the local stencil (x0, x1, x2, o_e) inside the 18-coordinate flap stencil."""
    verts = [0, 1, 2, 3 + e]
    return np.concatenate([np.arange(3 * v, 3 * v + 3) for v in verts])


def orthonormal_frames(x, faces):
    """Per-face frames ``B = [t1, t2]`` (m, 3, 2) and ``M = Bᵀ D`` (m, 2, 2), upper triangular."""
    p = x[faces]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    n = normalize(cross(e1, e2))
    t1 = normalize(e1)
    t2 = cross(n, t1)
    B = np.stack([t1, t2], axis=2)
    M = np.zeros((len(faces), 2, 2))
    M[:, 0, 0] = np.linalg.norm(e1, axis=1)
    M[:, 0, 1] = (t1 * e2).sum(1)
    M[:, 1, 1] = (t2 * e2).sum(1)
    return B, M
