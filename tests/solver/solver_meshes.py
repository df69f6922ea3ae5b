"""Small deterministic test meshes (no files): bumpy grids with boundary, spheres, strips."""

import numpy as np

from plastic_deform.solver.mesh import Topology


def grid(n=5, bump=0.2, jitter=0.0, seed=0):
    """(n x n)-vertex grid on [0,1]^2 with a smooth bump z and optional random jitter."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    X = np.stack([u.ravel(), v.ravel(), bump * np.sin(3 * u.ravel()) * np.cos(2 * v.ravel())], 1)
    if jitter:
        X += jitter * np.random.default_rng(seed).standard_normal(X.shape) / n
    F = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            F += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]] if (i + j) % 2 else \
                 [[a, a + 1, a + n], [a + 1, a + n + 1, a + n]]
    return X, np.array(F)


def flat_grid(nx, ny):
    """Flat (nx+1) x (ny+1) vertex grid of unit squares in z = 0, 2 nx ny consistently
    oriented triangles."""
    x, y = np.meshgrid(np.arange(nx + 1, dtype=float), np.arange(ny + 1, dtype=float), indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    a = (i * (ny + 1) + j).ravel()
    b, c, d = a + ny + 1, a + ny + 2, a + 1
    return v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def icosphere(subdivisions=2):
    """Unit icosphere, outward oriented."""
    p = (1 + 5 ** 0.5) / 2
    V = np.array([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p],
                  [0, -1, -p], [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]], float)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(subdivisions):
        E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(E, axis=0, return_inverse=True)
        mid = V[uniq[:, 0]] + V[uniq[:, 1]]
        base = len(V)
        V = np.vstack([V, mid / np.linalg.norm(mid, axis=1, keepdims=True)])
        ab, bc, ca = (base + inv.reshape(-1)).reshape(3, len(F))
        a, b, c = F.T
        F = np.concatenate([np.c_[a, ab, ca], np.c_[b, bc, ab], np.c_[c, ca, bc], np.c_[ab, bc, ca]])
    p = V[F]
    if np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() < 0:
        F = F[:, [0, 2, 1]]
    return V, F


def topology(F, n):
    return Topology(F, n)
