"""Landmarks anywhere on the surface: (face, barycentric) points in solve() and check_landmarks()."""

import numpy as np
import pytest

from plastic_deform.solver import LandmarkError, Settings, solve
from plastic_deform.solver.linalg import rodrigues
from plastic_deform.solver.mesh import check_landmarks
from plastic_deform.solver.plasticity import identity_plasticity

from solver_meshes import grid, icosphere


def pull_case():
    X, F = grid(9, bump=0.2)
    fixed = np.arange(9)                                   # one clamped row
    lm = np.array([76, 80])
    return X, F, lm, X[lm] + [0.0, 0.3, 0.4], fixed


def at_vertex(F, v):
    """The surface point (face, w) that is exactly vertex v: weight 1 at v's corner of a face."""
    f = int(np.flatnonzero((F == v).any(axis=1))[0])
    w = (F[f] == v).astype(float)
    return f, tuple(w)


def test_a_barycentric_landmark_at_a_vertex_gives_the_vertex_landmark_result():
    X, F, lm, d, fixed = pull_case()
    by_vertex = solve(X, F, lm, d, fixed)
    by_point = solve(X, F, [at_vertex(F, lm[0]), int(lm[1])], d, fixed)
    np.testing.assert_allclose(by_point.vertices, by_vertex.vertices, rtol=0, atol=1e-12)
    assert by_point.landmark_error_diag100 == pytest.approx(by_vertex.landmark_error_diag100, abs=1e-12)


def test_a_face_centre_landmark_reaches_its_target():
    X, F, lm, _, fixed = pull_case()
    faces = [int(np.flatnonzero((F == v).any(axis=1))[0]) for v in lm]
    centre = X[F[faces]].mean(axis=1)
    targets = centre + [0.0, 0.1, 0.2]
    s = Settings()
    r = solve(X, F, [(f, (1 / 3, 1 / 3, 1 / 3)) for f in faces], targets, fixed, s)
    assert r.landmark_error_diag100 <= s.landmark_tolerance
    diag = np.linalg.norm(np.ptp(X, axis=0))
    reached = r.vertices[F[faces]].mean(axis=1)            # the deformed face centres themselves
    assert np.linalg.norm(reached - targets, axis=1).max() * 100 / diag <= s.landmark_tolerance
    np.testing.assert_array_equal(r.vertices[fixed], X[fixed])


def test_surface_landmarks_alone_place_a_free_part_by_its_rigid_motion():
    X, F = icosphere(2)
    R, t = rodrigues(np.array([0.4, -1.1, 0.7])), np.array([0.3, -2.0, 1.5])
    points = [(0, (0.2, 0.3, 0.5)), (33, (0.6, 0.2, 0.2)), (71, (0.1, 0.1, 0.8)),
              (120, (1 / 3, 1 / 3, 1 / 3)), (200, (0.5, 0.5, 0.0))]
    rest = np.array([np.array(w) @ X[F[f]] for f, w in points])
    r = solve(X, F, points, rest @ R.T + t)
    assert r.converged
    assert np.abs(r.vertices - (X @ R.T + t)).max() < 1e-9
    assert np.abs(r.plastic.as_array() - identity_plasticity(len(F))).max() < 1e-9


def test_falloff_is_measured_from_the_surface_point():
    X, F, lm, _, fixed = pull_case()
    f = int(np.flatnonzero((F == lm[0]).any(axis=1))[0])
    point = X[F[f]].mean(axis=0)
    radius = 0.35
    r = solve(X, F, [(f, (1 / 3, 1 / 3, 1 / 3))], [point + [0.0, 0.1, 0.2]], fixed,
              Settings(falloff=radius))
    diag = np.linalg.norm(np.ptp(X, axis=0))
    d = np.linalg.norm(X[F].mean(axis=1) - point, axis=1) / diag
    p = r.plastic.as_array()
    np.testing.assert_array_equal(p[d > radius], identity_plasticity(int((d > radius).sum())))
    assert np.abs(p[d < radius / 3] - identity_plasticity(int((d < radius / 3).sum()))).max() > 1e-4


def test_check_landmarks_builds_barycentric_rows():
    F = np.array([[0, 1, 2], [1, 3, 2]])
    W, tg, fx, w, _ = check_landmarks(4, [(1, (0.2, 0.3, 0.5)), 0, (0, (0.0, 1.0, 0.0))],
                                   np.zeros((3, 3)), triangles=F)
    np.testing.assert_array_equal(W.toarray(), [[0, 0.2, 0.5, 0.3], [1, 0, 0, 0], [0, 1, 0, 0]])
    assert W.nnz == 5                                      # the zero weights are not stored


#: Bad surface points on the two faces [[0, 1, 4], [0, 4, 3]], with the message each gets (as a
#: landmark and as an anchor).
BAD_POINTS = [
    ((7, (0.2, 0.3, 0.5)), "face index out of range 0..1"),
    ((-1, (0.2, 0.3, 0.5)), "face index out of range"),
    ((1, (0.2, 0.3, 0.6)), "not summing to 1"),
    ((1, (1.2, -0.2, 0.0)), "negative barycentric"),
    ((1, (np.nan, 0.5, 0.5)), "non-finite barycentric"),
    ((1, (0.5, 0.5)), "must be a vertex index or"),
    ((1.0, (0.2, 0.3, 0.5)), "face must be an integer"),
    ((1, ("a", 0.3, 0.5)), "must be 3 numbers"),
]


@pytest.mark.parametrize("role", ["landmarks", "fixed"])
@pytest.mark.parametrize("point, why", BAD_POINTS)
def test_bad_surface_points_are_refused_naming_the_landmark_or_anchor(point, why, role):
    X, F = grid(3, bump=0.0)[0], np.array([[0, 1, 4], [0, 4, 3]])
    X0, F0 = X.copy(), F.copy()
    landmarks, fixed = ([4, point], [0]) if role == "landmarks" else ([4], [0, point])
    with pytest.raises(LandmarkError, match=why) as info:
        solve(X, F, landmarks, np.zeros((len(landmarks), 3)), fixed=fixed)
    assert info.value.elements[role].tolist() == [1]
    if "out of range" in why or "summing" in why:
        assert ("#1 (face" if role == "landmarks" else "anchor #1 (face") in str(info.value)
    np.testing.assert_array_equal(X, X0)
    np.testing.assert_array_equal(F, F0)


def test_a_surface_point_on_fixed_vertices_only_is_refused():
    F = np.array([[0, 1, 2], [1, 3, 2]])
    with pytest.raises(LandmarkError, match="on fixed vertices only") as info:
        check_landmarks(4, [3, (0, (0.5, 0.5, 0.0))], np.zeros((2, 3)), fixed=[0, 1], triangles=F)
    assert info.value.elements["landmarks"].tolist() == [1]
    # one free corner with weight is enough to move it
    check_landmarks(4, [3, (0, (0.5, 0.25, 0.25))], np.zeros((2, 3)), fixed=[0, 1], triangles=F)
