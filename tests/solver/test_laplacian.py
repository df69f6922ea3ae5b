"""Plastic Laplacian checks of docs/design.md §7."""

import numpy as np

from plastic_deform.solver.laplacian import plastic_laplacian
from plastic_deform.solver.plasticity import RestGeometry, identity_plasticity

from solver_meshes import grid, icosphere, topology


def operator(X, F):
    rest = RestGeometry(X, F, topology(F, len(X)).neighbors)
    return rest, plastic_laplacian(rest, X)


def test_identity_and_uniform_growth_are_free_on_a_curved_mesh():
    X, F = icosphere(2)
    _, L = operator(X * [1.0, 0.7, 0.5], F)
    p = identity_plasticity(len(F))
    assert np.abs(L @ p.ravel()).max() < 1e-12
    p[:, 0] = p[:, 2] = 1.7
    assert np.abs(L @ p.ravel()).max() < 1e-11


def test_constant_physical_stretch_on_a_flat_mesh_is_free():
    X, F = grid(6, bump=0.0, jitter=0.3)
    X[:, 2] = 0
    rest, L = operator(X, F)
    A = np.array([[1.4, -0.4], [-0.4, 0.7]])
    B2 = rest.B[:, :2, :]                                   # world-xy rows of each face frame
    U = np.swapaxes(B2, 1, 2) @ A @ B2
    p = identity_plasticity(len(F))
    p[:, :3] = np.stack([U[:, 0, 0], U[:, 0, 1], U[:, 1, 1]], 1)
    p[:, 3:] = [0.1, 0.2, -0.3]                             # constant rotation: also free
    assert np.abs(L @ p.ravel()).max() < 1e-11


def test_rotation_rows_are_the_face_graph_umbrella():
    X, F = grid(5, bump=0.2)
    rest, L = operator(X, F)
    theta = np.random.default_rng(0).standard_normal((len(F), 3))
    p = identity_plasticity(len(F))
    p[:, 3:] = theta
    Lp = (L @ p.ravel()).reshape(-1, 6)[:, 3:]
    nb = rest.neighbors
    # Recompute (1/√A_t) Σ_u w_tu (θ_t − θ_u) with w = |e| / centroid distance.
    c = X[F].mean(1)
    expected = np.zeros_like(theta)
    for t in range(len(F)):
        for e in range(3):
            u = nb[t, e]
            if u >= 0:
                a, b = F[t, (e + 1) % 3], F[t, (e + 2) % 3]
                w = np.linalg.norm(X[a] - X[b]) / np.linalg.norm(c[t] - c[u])
                expected[t] += w * (theta[t] - theta[u])
    expected /= np.sqrt(rest.area)[:, None]
    np.testing.assert_allclose(Lp, expected, atol=1e-12)


def test_norm_does_not_depend_on_the_face_frame_choice():
    X, F = grid(5, bump=0.3, jitter=0.2)
    rest, L = operator(X, F)
    rng = np.random.default_rng(1)
    p = identity_plasticity(len(F)) + 0.3 * rng.standard_normal((len(F), 6))
    F2 = F.copy()
    F2[::3] = np.roll(F[::3], 1, axis=1)                    # same faces, other first edge
    rest2, L2 = operator(X, F2)
    # Re-express U in the new frames: U' = P U Pᵀ with P = B'ᵀ B.
    P = np.swapaxes(rest2.B, 1, 2) @ rest.B
    U = np.stack([np.stack([p[:, 0], p[:, 1]], -1), np.stack([p[:, 1], p[:, 2]], -1)], -2)
    U2 = P @ U @ np.swapaxes(P, 1, 2)
    p2 = p.copy()
    p2[:, :3] = np.stack([U2[:, 0, 0], U2[:, 0, 1], U2[:, 1, 1]], 1)
    assert not np.allclose(p2, p)
    np.testing.assert_allclose(np.linalg.norm(L2 @ p2.ravel()), np.linalg.norm(L @ p.ravel()), rtol=1e-12)
    # and any wrong frame handling would show up in the unrotated p:
    assert abs(np.linalg.norm(L2 @ p.ravel()) - np.linalg.norm(L @ p.ravel())) > 1e-6
