"""Plastic Laplacian (paper Sec. 4.3, Eqs. 19–20; docs/design.md §7) and the bias metric.

    (L θ)_t = Σ_u w_tu (θ_t − θ_u)                       world-frame rotations (Eq. 20)
    (L U)_t = Σ_u w_tu (U_t − Q_ut U_u Q_utᵀ)            Q_ut = B_tᵀ R_{u→t} B_u   (Eq. 19)

``R_{u→t}`` unfolds face u about the shared edge into t's plane, so ``Q_ut`` is the 2x2 rotation
between the two orthonormal frames. Resolution independence (docs/design.md §12): ``w_tu = |e| / d_tu``
(edge length over centroid distance, the finite-volume weight), and the residual row of face t is
``(1/√A_t) Σ_u ...`` so that ``|L p|² ≈ ∫ |Δp|² dA``. Symmetric 2x2 entries are measured in the
Frobenius norm (weights 1, √2, 1), which makes ``|L p|`` independent of each face's frame choice.
"""

import numpy as np
import scipy.sparse as sp

from .forms import SYM_BASIS, mat_to_sym
from .linalg import cross, normalize, rodrigues

FROBENIUS = np.array([1.0, np.sqrt(2.0), 1.0, 1.0, 1.0, 1.0])


def unfolding_rotations(rest, t, u):
    """Q_ut (len(t), 2, 2): rotation taking u's frame coordinates into t's, after unfolding."""
    nt, nu = normalize(rest.N[t]), normalize(rest.N[u])
    c = cross(nu, nt)                      # along the shared edge, |c| = sin(dihedral)
    sin = np.linalg.norm(c, axis=1)
    angle = np.arctan2(sin, np.clip((nu * nt).sum(1), -1.0, 1.0))
    axis = c / np.where(sin > 1e-12, sin, 1.0)[:, None]
    R = rodrigues(axis * angle[:, None])
    return np.swapaxes(rest.B[t], 1, 2) @ R @ rest.B[u]


def stretch_transport(Q):
    """Linear map on symmetric 3-vectors: s_u -> sym-vector of Q U(s_u) Qᵀ, shape (k, 3, 3)."""
    return np.stack([mat_to_sym(Q @ SYM_BASIS[c] @ np.swapaxes(Q, 1, 2)) for c in range(3)], axis=2)


def plastic_laplacian(rest, X):
    """Sparse residual operator L_A (6m x 6m) with |L_A p|² ≈ ∫|Δp|² (Frobenius-weighted)."""
    faces, nbrs = rest.faces, rest.neighbors
    m = len(faces)
    t, e = np.nonzero(nbrs >= 0)
    u = nbrs[t, e]
    a, b = faces[t, (e + 1) % 3], faces[t, (e + 2) % 3]
    centroid = X[faces].mean(axis=1)
    w = np.linalg.norm(X[a] - X[b], axis=1) / np.linalg.norm(centroid[t] - centroid[u], axis=1)
    Q = unfolding_rotations(rest, t, u)
    T = stretch_transport(Q)
    blocks = np.zeros((len(t), 6, 6))
    blocks[:, :3, :3] = T
    blocks[:, 3:, 3:] = np.eye(3)
    scale = 1 / np.sqrt(rest.area)
    diag = np.bincount(t, weights=w, minlength=m)
    rows, cols, vals = [], [], []
    k = np.arange(6)
    # diagonal: Σ_u w_tu I6
    rows.append(np.repeat(6 * np.arange(m), 6) + np.tile(k, m))
    cols.append(rows[-1])
    vals.append(np.repeat(diag * scale, 6))
    # off-diagonal: -w_tu T_ut
    r = (6 * t)[:, None, None] + k[None, :, None] + 0 * k[None, None, :]
    c = (6 * u)[:, None, None] + 0 * k[None, :, None] + k[None, None, :]
    rows.append(r.ravel()), cols.append(c.ravel())
    vals.append((-(w * scale[t])[:, None, None] * blocks).ravel())
    L = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(6 * m, 6 * m))
    return sp.diags(np.tile(FROBENIUS, m)) @ L


def bias_weights(rest):
    """Diagonal D (6m,) with |√D (p − p0)|² ≈ ∫ |p − p0|²_F dA."""
    return (rest.area[:, None] * FROBENIUS ** 2).ravel()
