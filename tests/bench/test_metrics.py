"""Exact-answer tests of bench.metrics (fast: a few seconds)."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))   # repository root -> `import bench`

from bench import metrics as M  # noqa: E402
from bench.cases import grid_plate, icosphere, open_tube  # noqa: E402


def unit_cube():
    V = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], dtype=float)
    # outward-oriented quads split into triangles
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    F = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    return V, F


def test_volume_cube_and_tetra_exact():
    V, F = unit_cube()
    assert M.volume(V, F) == pytest.approx(1.0, abs=1e-15)
    assert M.volume(V + 5.0, F) == pytest.approx(1.0, abs=1e-12)    # origin-independent (closed)
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    tf = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    assert M.volume(tet, tf) == pytest.approx(1 / 6, abs=1e-15)
    assert M.volume(tet, tf[:, ::-1]) == pytest.approx(-1 / 6, abs=1e-15)
    assert M.relative_volume_change(V, 1.5 * V, F) == pytest.approx(1.5 ** 3 - 1)
    assert M.is_closed(F) and not M.is_closed(F[1:])


def test_capped_volume_closes_each_hole_from_its_centroid():
    V, F = unit_cube()
    lidless = F[2:]                                   # the bottom face (z = 0) removed
    caps, loops = M.boundary_caps(lidless)
    assert len(loops) == 1 and sorted(loops[0]) == [0, 1, 2, 3] and len(caps) == 4
    for shift in (0.0, 5.0):                          # capped, the volume is origin-independent
        assert M.capped_volume(V + shift, lidless) == pytest.approx(1.0, abs=1e-12)
    assert M.capped_volume(V, F) == M.volume(V, F)    # closed: nothing to cap
    # An open tube of n-gon rings: the prism of the n-gon, both ends capped.
    n, length, radius = 32, 4.0, 0.5
    V, F = open_tube(rings=9, segments=n, length=length, radius=radius)
    assert len(M.boundary_caps(F)[1]) == 2
    prism = n / 2 * radius ** 2 * np.sin(2 * np.pi / n) * length
    assert M.capped_volume(V, F) == pytest.approx(prism, rel=1e-12)
    assert M.encloses_volume(V, F)
    assert M.relative_volume_change(V, 1.5 * V, F) == pytest.approx(1.5 ** 3 - 1)
    assert not M.encloses_volume(*grid_plate(5))      # a sheet encloses nothing worth comparing


def test_sphere_mean_curvature_is_one_over_r():
    for r in (1.0, 3.0):
        V, F = icosphere(3, r)
        H = M.mean_curvature(V, F, length_scale=1.0)
        assert np.allclose(H, 1.0 / r, rtol=1e-4)            # positive: outward normals
        Hb = M.mean_curvature(V, F, length_scale=1.0, area="barycentric")
        assert np.allclose(Hb, 1.0 / r, rtol=0.2)          # cruder at valence-5 vertices
        # default scale = own bbox diagonal (2r*sqrt(3)): dimensionless
        assert np.allclose(M.mean_curvature(V, F), 2 * np.sqrt(3), rtol=1e-4)
    V, F = icosphere(3, 1.0)
    assert np.allclose(M.mean_curvature(V, F[:, ::-1], 1.0), -1.0, rtol=1e-4)   # inward: negative
    assert np.allclose(M.mean_curvature(V, F, 1.0, signed=False), 1.0, rtol=1e-4)


def test_cylinder_mean_curvature_half_over_r():
    V, F = open_tube(rings=41, segments=64, length=4.0, radius=0.5)
    H = M.mean_curvature(V, F, 1.0)
    interior = ~M.boundary_vertices(F, len(V))
    assert np.allclose(H[interior], 1.0, rtol=2e-3)          # H = 1/(2r)


def test_plane_mean_curvature_zero():
    V, F = grid_plate(21)
    rng = np.random.default_rng(0)
    V[:, :2] += rng.uniform(-0.01, 0.01, (len(V), 2))        # irregular but flat
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    H = M.mean_curvature(V @ R.T + 3.0, F)
    interior = ~M.boundary_vertices(F, len(V))
    assert interior.sum() == 19 * 19
    assert np.abs(H[interior]).max() < 1e-9


def test_curvature_change_of_scaled_mesh():
    V, F = icosphere(3, 1.0)
    diag = M.bbox_diagonal(V)
    for s in (1.5, 0.5):
        st = M.curvature_change_stats(V, s * V + 0.3, F)
        Hr = M.mean_curvature(V, F, diag)
        expect = np.abs(Hr) * abs(1 - 1 / s)                 # H scales exactly as 1/s
        assert st["n"] == len(V)
        assert st["max"] == pytest.approx(expect.max(), rel=1e-10)
        assert st["mean"] == pytest.approx(expect.mean(), rel=1e-10)
        assert st["p99"] == pytest.approx(np.percentile(expect, 99), rel=1e-10)
    # rigid motion: no change
    R = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    assert M.curvature_change_stats(V, V @ R.T + 1, F)["max"] < 1e-9
    # boundary vertices are excluded
    Vp, Fp = grid_plate(11)
    assert M.curvature_change_stats(Vp, Vp * 2, Fp)["n"] == 81


def test_landmark_error_diag100():
    V, F = unit_cube()                                        # diag sqrt(3)
    lm = np.array([0, 7])
    targets = V[lm]
    err = M.landmark_error_diag100(V, lm, targets, V)
    assert err == (0.0, 0.0)
    X = 2.0 * V                                               # scaled about the origin
    mx, rms = M.landmark_error_diag100(X, lm, targets, V)
    # vertex 0 at origin does not move; vertex 7 moves by sqrt(3) = the diagonal -> 100
    assert mx == pytest.approx(100.0)
    assert rms == pytest.approx(100.0 / np.sqrt(2))
    assert M.landmark_error_diag100(X, [], np.zeros((0, 3)), V) == (0.0, 0.0)


def test_rms_to_ground_truth():
    V, F = icosphere(2)
    gt = 1.5 * V
    assert M.rms_to_ground_truth_percent_diag(gt, gt, V) == 0.0
    shifted = gt + np.array([0, 0, 0.01 * M.bbox_diagonal(V)])
    assert M.rms_to_ground_truth_percent_diag(shifted, gt, V) == pytest.approx(1.0)


def _tri_tri_reference(A, B, eps=1e-12):
    """Independent scalar Möller-style test: intervals of the two triangles on the line where
    their planes meet (non-coplanar pairs only)."""
    def plane_interval(T, P):
        n = np.cross(P[1] - P[0], P[2] - P[0])
        d = (T - P[0]) @ n
        if np.all(d > eps) or np.all(d < -eps):
            return None, d
        return True, d
    okA, dA = plane_interval(A, B)
    okB, dB = plane_interval(B, A)
    if okA is None or okB is None:
        return False
    nA, nB = np.cross(A[1] - A[0], A[2] - A[0]), np.cross(B[1] - B[0], B[2] - B[0])
    L = np.cross(nA, nB)

    def interval(T, d):
        pts = []
        for i in range(3):
            j = (i + 1) % 3
            if d[i] * d[j] < 0:
                p = T[i] + (T[j] - T[i]) * d[i] / (d[i] - d[j])
                pts.append(p @ L)
            elif abs(d[i]) <= eps:
                pts.append(T[i] @ L)
        return min(pts), max(pts)
    a0, a1 = interval(A, dA)
    b0, b1 = interval(B, dB)
    return a0 <= b1 and b0 <= a1


def test_self_intersections_small_cases():
    A = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    B = np.array([[0.2, 0.2, -0.5], [0.3, 0.2, 0.5], [0.25, 0.8, 0.5]], float)   # pierces A
    V = np.vstack([A, B])
    assert M.self_intersections(V, np.array([[0, 1, 2], [3, 4, 5]])) == 1
    n, pairs = M.self_intersections(V, np.array([[0, 1, 2], [3, 4, 5]]), return_pairs=True)
    assert n == 1 and pairs.tolist() == [[0, 1]]
    # disjoint
    V2 = np.vstack([A, B + [5, 0, 0]])
    assert M.self_intersections(V2, np.array([[0, 1, 2], [3, 4, 5]])) == 0
    # sharing a vertex (and even crossing near it) is adjacency, not intersection
    V3 = np.vstack([A, [[0.3, 0.3, -0.5], [0.3, 0.3, 0.5]]])
    assert M.self_intersections(V3, np.array([[0, 1, 2], [0, 3, 4]])) == 0
    # closed meshes without intersections
    for V4, F4 in (icosphere(3), unit_cube(), open_tube()):
        assert M.self_intersections(V4, F4) == 0


def test_self_intersections_two_overlapping_spheres_vs_brute_force():
    V, F = icosphere(2)
    V2 = np.vstack([V, V * 0.8 + [1.2, 0.1, 0.05]])
    F2 = np.vstack([F, F + len(V)])
    n, pairs = M.self_intersections(V2, F2, return_pairs=True)
    assert n > 20
    assert np.all(pairs[:, 0] < len(F)) and np.all(pairs[:, 1] >= len(F))   # only across spheres
    # brute force with the independent reference test on every cross pair with AABB overlap
    P = V2[F2]
    lo, hi = P.min(1), P.max(1)
    i, j = np.meshgrid(np.arange(len(F)), np.arange(len(F), 2 * len(F)), indexing="ij")
    i, j = i.ravel(), j.ravel()
    ov = np.all((lo[i] <= hi[j]) & (lo[j] <= hi[i]), axis=1)
    ref = {(a, b) for a, b in zip(i[ov], j[ov]) if _tri_tri_reference(P[a], P[b])}
    assert ref == {tuple(p) for p in pairs.tolist()}


def test_self_intersection_random_soup_vs_brute_force():
    rng = np.random.default_rng(3)
    m = 150
    V = rng.uniform(0, 1, (3 * m, 3))
    C = rng.uniform(0, 1, (m, 1, 3))
    V = (C + 0.3 * (V.reshape(m, 3, 3) - 0.5)).reshape(-1, 3)
    F = np.arange(3 * m).reshape(m, 3)
    n, pairs = M.self_intersections(V, F, return_pairs=True)
    P = V[F]
    ref = {(a, b) for a in range(m) for b in range(a + 1, m) if _tri_tri_reference(P[a], P[b])}
    assert len(ref) > 5
    assert ref == {tuple(p) for p in pairs.tolist()}


def test_flipped_or_collapsed():
    V, F = grid_plate(11)
    out = M.flipped_or_collapsed(V, V, F)
    assert out["count"] == 0 and out["folded"] == 0
    # push one interior vertex far through a neighbor: its fan folds over
    X = V.copy()
    c = 5 * 11 + 5
    X[c, :2] += [0.25, 0.0]
    out = M.flipped_or_collapsed(V, X, F)
    assert out["count"] > 0 and out["flipped_vs_rest"] > 0
    # collapse: one triangle shrunk to a point
    Z = V.copy()
    Z[F[0]] = Z[F[0][0]]                                        # one triangle to a point
    assert M.flipped_or_collapsed(V, Z, F)["collapsed"] >= 1
    # a large rigid rotation of a closed shape flips nothing (rotation invariant)
    S, SF = icosphere(2)
    R = np.array([[-1.0, 0, 0], [0, -1, 0], [0, 0, 1]])
    out = M.flipped_or_collapsed(S, S @ R.T, SF)
    assert out["count"] == 0 and out["folded"] == 0
    # a vertex pushed tangentially past its neighbor folds its fan over
    u = SF[SF[:, 0] == 0][0, 1]
    T = S.copy()
    T[0] = S[u] + 1.5 * (S[u] - S[0])
    out = M.flipped_or_collapsed(S, T, SF)
    assert out["count"] > 0 and out["folded_rest"] == 0


def test_area_ratio_stats():
    V, F = icosphere(2)
    st = M.area_ratio_stats(V, 1.5 * V, F)
    assert st["min"] == pytest.approx(2.25) and st["max"] == pytest.approx(2.25)


def test_region_area_ratio_of_a_stretched_half_plate():
    V, F = grid_plate(21)
    right = np.flatnonzero(V[:, 0] >= 0.5)
    X = V.copy()
    X[right, 0] = 0.5 + 1.5 * (V[right, 0] - 0.5)         # the right half lengthened 1.5x
    r = M.region_area_ratio(V, X, F, right)
    assert r["mean"] == pytest.approx(1.5) and r["total"] == pytest.approx(1.5)
    assert r["faces"] == 400                                 # only faces with all corners inside
    whole = M.region_area_ratio(V, X, F, np.arange(len(V)))
    assert whole["total"] == pytest.approx(1.25) and whole["faces"] == 800
    assert M.region_area_ratio(V, X, F, [0])["faces"] == 0


def test_self_intersection_speed_25k():
    import time
    V, F = icosphere(6)                        # 40962 V, 81920 F (well above 25k)
    rng = np.random.default_rng(0)
    X = V * (1 + 0.002 * rng.standard_normal((len(V), 1)))
    t = time.process_time()            # CPU time: a busy machine does not stretch it
    assert M.self_intersections(X, F) == 0
    assert time.process_time() - t < 10.0
