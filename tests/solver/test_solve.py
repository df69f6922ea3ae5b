"""solve(): known answers, rigid modes, loose parts, progress, cancel, warm start, bad input."""

import threading

import numpy as np
import pytest

from plastic_deform.solver import LandmarkError, MeshError, PlasticState, Settings, SolverError, solve
from plastic_deform.solver.linalg import rodrigues
from plastic_deform.solver.plasticity import identity_plasticity

from solver_meshes import grid, icosphere


def flat(n=7):
    X, F = grid(n, bump=0.0)
    return X, F


def test_rigid_motion_of_all_targets_gives_the_rigid_motion_and_no_plasticity():
    X, F = icosphere(2)
    R, t = rodrigues(np.array([0.4, -1.1, 0.7])), np.array([0.3, -2.0, 1.5])
    lm = np.array([0, 17, 40, 77, 101, 150])
    for prealign in (True, False):
        r = solve(X, F, lm, X[lm] @ R.T + t, settings=Settings(prealign=prealign))
        assert r.converged
        tol = 1e-9 if prealign else 1e-4
        assert np.abs(r.vertices - (X @ R.T + t)).max() < tol
        assert np.abs(r.plastic.as_array() - identity_plasticity(len(F))).max() < tol
        assert r.landmark_error_diag100 < 100 * tol
        assert any("no anchor" in msg for msg in r.messages)


def test_uniform_growth_of_a_flat_mesh_from_landmarks():
    X, F = flat()
    lm = np.array([6, 42, 48])
    r = solve(X, F, lm, 1.5 * X[lm], fixed=[0], settings=Settings(beta=0.0))
    assert r.converged
    assert np.abs(r.vertices - 1.5 * X).max() < 1e-4
    np.testing.assert_allclose(r.vertices[0], X[0])


def pull_case():
    X, F = grid(9, bump=0.2)
    fixed = np.arange(9)                                   # one clamped row
    lm = np.array([76, 80])
    return X, F, lm, X[lm] + [0.0, 0.3, 0.4], fixed


def test_progress_is_reported_every_iteration_in_order():
    X, F, lm, d, fixed = pull_case()
    seen = []
    r = solve(X, F, lm, d, fixed, progress=lambda it, x: seen.append((it.index, it.seconds, x.copy())))
    assert [s[0] for s in seen] == list(range(len(r.iterations)))
    assert all(a[1] <= b[1] for a, b in zip(seen, seen[1:]))
    np.testing.assert_allclose(seen[-1][2], r.vertices)
    assert r.iterations[-1].landmark_max < r.iterations[0].landmark_max
    np.testing.assert_array_equal(r.vertices[fixed], X[fixed])


@pytest.mark.parametrize("kind", ["event", "callable"])
def test_cancel_returns_the_best_iterate_so_far(kind):
    X, F, lm, d, fixed = pull_case()
    event, seen = threading.Event(), []

    def progress(it, x):
        seen.append(x.copy())
        if it.index == 1:
            event.set()
    cancel = event if kind == "event" else event.is_set
    r = solve(X, F, lm, d, fixed, progress=progress, cancel=cancel)
    assert r.cancelled and not r.converged and r.stop_reason == "cancelled"
    assert len(r.iterations) == 2
    np.testing.assert_allclose(r.vertices, seen[-1])


def test_cancel_before_start_leaves_the_mesh_unchanged():
    X, F, lm, d, fixed = pull_case()
    r = solve(X, F, lm, d, fixed, cancel=lambda: True)
    assert r.cancelled
    np.testing.assert_array_equal(r.vertices, X)


def test_warm_start_from_the_previous_plastic_state():
    # A pull whose result is a stable equilibrium: pulled 0.4 out, this grid ends at a saddle
    # (the projected Newton step lowers E linearly there), which a warm start rightly leaves.
    X, F, lm, _, fixed = pull_case()
    d = X[lm] + [0.0, 0.3, 0.3]
    cold = solve(X, F, lm, d, fixed)
    warm = solve(X, F, lm, d, fixed, warm_start=cold.plastic)
    assert len(warm.iterations) < len(cold.iterations)
    assert np.abs(warm.vertices - cold.vertices).max() < 2e-3 * np.linalg.norm(np.ptp(X, axis=0))


def test_loose_part_without_landmarks_stays_put_and_unreferenced_vertices_too():
    X, F = grid(5, bump=0.1)
    X2, F2 = X + [3.0, 0, 0], F + len(X)
    V = np.vstack([X, X2, [[np.nan, 0.0, 0.0]]])            # last vertex is used by no triangle
    T = np.vstack([F, F2])
    r = solve(V, T, [24], [X[24] + [0, 0, 0.3]], fixed=[0, 1, 2, 3, 4],
              settings=Settings(follow_loose_parts=False))
    np.testing.assert_array_equal(r.vertices[len(X):2 * len(X)], X2)
    assert np.isnan(r.vertices[-1, 0])
    assert any("left in place" in m for m in r.messages)
    assert r.landmark_error_diag100 < 1.0


def test_collinear_anchors_leave_a_hinge_the_solver_uses():
    X, F = flat(7)
    hinge = np.arange(7)                                    # the row y = 0: collinear anchors
    lm = np.array([45, 48])
    angle = 0.8                                             # rotate the far edge about the hinge
    R = rodrigues(np.array([angle, 0.0, 0.0]))
    r = solve(X, F, lm, X[lm] @ R.T, fixed=hinge)
    assert any("collinear" in m for m in r.messages)
    np.testing.assert_array_equal(r.vertices[hinge], X[hinge])
    assert np.abs(r.vertices - X @ R.T).max() < 1e-6       # a pure hinge rotation, no bending


def test_bad_input_is_refused_with_the_offending_elements():
    X, F = flat(4)
    lm, d = [15], [[1.0, 1.0, 0.5]]
    with pytest.raises(MeshError) as e:                      # three faces on one edge
        solve(np.vstack([X, [[0.5, 0.5, 1.0]]]), np.vstack([F, [[F[0, 0], F[0, 1], 16]]]), lm, d)
    assert "edges" in e.value.elements
    with pytest.raises(MeshError) as e:                      # one face flipped
        G = F.copy()
        G[3] = G[3, ::-1]
        solve(X, G, lm, d)
    assert "edges" in e.value.elements
    with pytest.raises(MeshError) as e:                      # zero-area triangle
        Y = X.copy()
        Y[F[0, 2]] = (Y[F[0, 0]] + Y[F[0, 1]]) / 2
        solve(Y, F, lm, d)
    assert 0 in e.value.elements["triangles"]
    with pytest.raises(LandmarkError):
        solve(X, F, [99], d)
    with pytest.raises(LandmarkError):
        solve(X, F, lm, [[np.nan, 0, 0]])
    with pytest.raises(LandmarkError):
        solve(X, F, [15, 15], [[1, 1, 0.5], [1, 1, 0.6]])
    with pytest.raises(LandmarkError):
        solve(X, F, [], np.zeros((0, 3)), fixed=[0])
    with pytest.raises(SolverError):
        solve(X, F, lm, d, warm_start=PlasticState.identity(3))
    with pytest.raises(SolverError):
        Settings().replace(alhpa=1.0)
