"""Anchors anywhere on the surface: (face, barycentric) points in ``fixed`` held exactly by the
tie of docs/design.md §6 (one vertex per anchor eliminated by an affine change of variables)."""

import numpy as np

from plastic_deform.solver import Settings, solve
from plastic_deform.solver.mesh import check_landmarks

from solver_meshes import grid, icosphere


def pull_case():
    X, F = grid(9, bump=0.2)
    return X, F, np.array([76, 80]), np.arange(9)              # one clamped row, two pulled corners


def diag(X):
    return np.linalg.norm(np.ptp(X, axis=0))


def point(X, F, f, w):
    return np.asarray(w) @ X[F[f]]


def test_a_surface_anchor_at_a_vertex_gives_the_vertex_anchor_result():
    X, F, lm, fixed = pull_case()
    d = X[lm] + [0.0, 0.3, 0.4]
    f = int(np.flatnonzero((F == 40).any(axis=1))[0])
    by_vertex = solve(X, F, lm, d, [*fixed, 40], Settings(max_iters=4))
    by_point = solve(X, F, lm, d, [*fixed, (f, tuple((F[f] == 40).astype(float)))], Settings(max_iters=4))
    np.testing.assert_array_equal(by_point.vertices, by_vertex.vertices)


def test_a_face_centre_anchor_stays_at_rest_while_a_landmark_pulls_on_both_backends():
    X, F, lm, fixed = pull_case()
    d = X[lm] + [0.0, 0.3, 0.4]
    f, w = 60, (1 / 3, 1 / 3, 1 / 3)
    runs = {b: solve(X, F, lm, d, [*fixed, (f, w)], Settings(backend=b)) for b in ("python", "igl")}
    for r in runs.values():
        assert r.converged and r.landmark_error_diag100 <= 0.1
        assert np.linalg.norm(point(r.vertices, F, f, w) - point(X, F, f, w)) <= 1e-9 * diag(X)
        assert np.abs(r.vertices[F[f]] - X[F[f]]).max() > 1e-3 * diag(X)   # the corners move
    free = solve(X, F, lm, d, fixed)                         # without it the point goes elsewhere
    assert np.linalg.norm(point(free.vertices, F, f, w) - point(X, F, f, w)) > 1e-2 * diag(X)
    gap = np.abs(runs["python"].vertices - runs["igl"].vertices).max()
    assert gap <= 1e-6 * diag(X)


def sphere_case():
    X, F = icosphere(2)
    top = int(np.argmax(X[:, 2]))
    return X, F, top, X[top] * 1.3


def faces_near(X, F, direction):
    return int(np.argmax(X[F].mean(axis=1) @ np.asarray(direction, float)))


def test_three_surface_anchors_leave_no_rigid_motion_one_leaves_the_turn_about_it():
    X, F, top, target = sphere_case()
    held = [(faces_near(X, F, v), (0.2, 0.3, 0.5)) for v in ([0, 0, -1], [1, 0, -0.3], [-0.5, 0.9, -0.3])]
    rest = np.array([point(X, F, f, w) for f, w in held])
    r = solve(X, F, [top], [target], held)
    assert not any("rigid motion" in m for m in r.messages), r.messages
    assert r.landmark_error_diag100 <= 0.1
    now = np.array([point(r.vertices, F, f, w) for f, w in held])
    assert np.linalg.norm(now - rest, axis=1).max() <= 1e-9 * diag(X)

    one = solve(X, F, [top], [X[top] + [0.6, 0.0, 0.0]], held[:1])
    assert any("one anchor: its placement is solved as a rigid motion" in m for m in one.messages)
    assert np.linalg.norm(point(one.vertices, F, *held[0]) - rest[0]) <= 1e-9 * diag(X)
    assert one.landmark_error_diag100 <= 0.1                 # it turns about the held point


def test_check_landmarks_returns_surface_anchor_rows():
    F = np.array([[0, 1, 2], [1, 3, 2]])
    _, _, fx, _, A = check_landmarks(
        5, [3], np.zeros((1, 3)), fixed=[4, (0, (0.0, 1.0, 0.0)), (1, (0.2, 0.3, 0.5)), (0, (0.5, 0.5, 0))],
        triangles=F)
    assert fx.tolist() == [1, 4]                             # (0, 1, 0) on face 0 is vertex 1
    np.testing.assert_allclose(A.toarray(), [[0, 0.2, 0.5, 0.3, 0], [0.5, 0.5, 0, 0, 0]])
    # on anchored vertices only: nothing more to hold
    _, _, fx, _, A = check_landmarks(4, [3], np.zeros((1, 3)), fixed=[0, 1, (0, (0.5, 0.5, 0.0))],
                                     triangles=F)
    assert fx.tolist() == [0, 1] and A.shape == (0, 4)


def test_with_symmetry_a_surface_anchor_gets_its_mirror_image():
    from plastic_deform.solver.symmetry import mirror_map

    X, F, top, _ = sphere_case()
    f, w = faces_near(X, F, [0.6, 0.3, -0.7]), (0.2, 0.3, 0.5)
    r = solve(X, F, [top], [X[top] + [0.4, 0.0, 0.3]], [(f, w)], Settings(symmetry="x", max_iters=12))
    mirror = mirror_map(X, F, "x")
    image = lambda x: np.asarray(w) @ x[mirror.vertices[F[f]]]   # noqa: E731  the mirrored point
    assert np.linalg.norm(point(r.vertices, F, f, w) - point(X, F, f, w)) <= 1e-9 * diag(X)
    assert np.linalg.norm(image(r.vertices) - image(X)) <= 1e-9 * diag(X)
    assert np.abs(r.vertices - mirror.positions(r.vertices)).max() <= 1e-6 * diag(X)


def test_a_warm_start_that_moved_the_point_starts_from_it_held():
    X, F, lm, fixed = pull_case()
    d = X[lm] + [0.0, 0.3, 0.4]
    f, w = 60, (0.5, 0.25, 0.25)
    before = solve(X, F, lm, d, fixed, Settings(max_iters=3))     # no anchor: the point moved
    assert np.linalg.norm(point(before.vertices, F, f, w) - point(X, F, f, w)) > 1e-2 * diag(X)
    r = solve(X, F, lm, d + [0.0, 0.0, 0.1], [*fixed, (f, w)], Settings(max_iters=3),
              warm_start=before.plastic)
    assert np.linalg.norm(point(r.vertices, F, f, w) - point(X, F, f, w)) <= 1e-9 * diag(X)


def test_anchors_that_repeat_a_point_or_fill_a_triangle_are_held_once():
    """Dependent rows (the same point twice) are dropped; three points of one triangle hold it."""
    X, F, lm, fixed = pull_case()
    d = X[lm] + [0.0, 0.3, 0.4]
    held = [(60, (0.5, 0.25, 0.25)), (60, (0.5, 0.25, 0.25)), (60, (0.2, 0.6, 0.2)), (60, (0.1, 0.1, 0.8))]
    r = solve(X, F, lm, d, [*fixed, *held], Settings(max_iters=3))
    assert r.iterations[-1].index >= 1
    np.testing.assert_allclose(r.vertices[F[60]], X[F[60]], rtol=0, atol=1e-9 * diag(X))
