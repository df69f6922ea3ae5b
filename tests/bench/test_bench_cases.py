"""The benchmark cases build, match the paper's counts where promised, and parse the
Botsch-Sorkine .sel/.def files correctly."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))   # repository root -> `import bench`

from bench import cases as C  # noqa: E402
from bench import metrics as M  # noqa: E402


def _check_case(case):
    n = len(case.vertices)
    assert case.vertices.shape == (n, 3) and case.vertices.dtype == np.float64
    assert case.triangles.ndim == 2 and case.triangles.shape[1] == 3
    assert case.triangles.min() >= 0 and case.triangles.max() < n
    assert case.targets.shape == (len(case.landmarks), 3)
    assert len(np.unique(case.landmarks)) == len(case.landmarks)
    assert len(np.intersect1d(case.landmarks, case.fixed)) == 0
    assert np.all(np.isfinite(case.targets))
    if case.ground_truth is not None:
        assert case.ground_truth.shape == case.vertices.shape
        assert np.allclose(case.ground_truth[case.landmarks], case.targets)
        assert np.allclose(case.ground_truth[case.fixed], case.vertices[case.fixed])
    # consistently oriented: no directed edge twice
    t = case.triangles
    d = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    assert len(np.unique(d, axis=0)) == len(d)


@pytest.mark.parametrize("name", ["squarespike", "sphere", "tube"])
def test_generated_cases(name):
    case = C.get_case(name)
    _check_case(case)
    again = C.get_case(name)                                   # deterministic
    assert np.array_equal(case.vertices, again.vertices)
    assert np.array_equal(case.triangles, again.triangles)
    assert M.self_intersections(case.vertices, case.triangles) == 0


def test_squarespike_matches_paper_counts():
    c = C.get_case("squarespike")
    assert (c.n_vertices, c.n_triangles) == (441, 800) == (c.paper_row["n_vertices"], c.paper_row["n_triangles"])
    assert len(c.fixed) == 80 and c.landmarks.tolist() == [220]
    assert np.allclose(c.vertices[220], [0.5, 0.5, 0]) and np.allclose(c.targets[0], [0.5, 0.5, 0.3])
    assert np.all(np.cross(c.vertices[c.triangles[:, 1]] - c.vertices[c.triangles[:, 0]],
                           c.vertices[c.triangles[:, 2]] - c.vertices[c.triangles[:, 0]])[:, 2] > 0)


def test_sphere_matches_paper_counts():
    c = C.get_case("sphere")
    assert (c.n_vertices, c.n_triangles, len(c.landmarks)) == (642, 1280, 6)
    assert np.allclose(np.linalg.norm(c.vertices, axis=1), 1.0)
    assert np.allclose(np.abs(c.vertices[c.landmarks]).sum(1), 1.0)      # axis points
    assert np.allclose(np.abs(c.targets).max(0), [1.5, 1.0, 1.0])
    assert M.volume(c.vertices, c.triangles) > 0 and M.is_closed(c.triangles)


def test_tube_setup():
    c = C.get_case("tube")
    assert (c.n_vertices, c.n_triangles, len(c.fixed), len(c.landmarks)) == (1760, 3456, 64, 32)
    assert np.allclose(c.vertices[c.landmarks, 0], 0.0)
    assert np.allclose(np.abs(c.vertices[c.fixed, 0]), 2.0)
    assert np.allclose(c.targets - c.vertices[c.landmarks], [0, 0, 1.5])
    b = M.boundary_vertices(c.triangles, c.n_vertices)
    assert b.sum() == 64 and np.all(b[c.fixed])


@pytest.mark.parametrize("name,counts", [
    ("cylinder", (4802, 9600, 241, 241)), ("cactus", (5261, 10518, 418, 446)),
    ("bar", (6084, 12106, 580, 382)), ("plane", (40401, 80000, 1608, 1809))])
def test_botsch_sorkine_cases(name, counts):
    c = C.get_case(name)
    _check_case(c)
    assert (c.n_vertices, c.n_triangles, len(c.landmarks), len(c.fixed)) == counts
    status = C.read_sel(C.mesh_dir() / f"botsch_sorkine_2008/{name}.sel", c.n_vertices)
    assert np.array_equal(np.flatnonzero(status == 0), c.fixed)
    assert np.array_equal(np.flatnonzero(status == 2), c.landmarks)
    T = C.read_def(C.mesh_dir() / f"botsch_sorkine_2008/{name}.def")
    assert np.allclose(c.targets, c.vertices[c.landmarks] @ T[:3, :3].T + T[:3, 3])
    # the handle transforms are rigid (rotation + translation) in this benchmark
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4)
    if c.paper_row is not None:      # Table 1 counts anchors as landmarks too
        assert (c.paper_row["n_vertices"], c.paper_row["n_triangles"]) == counts[:2]
        assert c.paper_row["n_landmarks"] == counts[2] + counts[3]


def test_sel_def_parsing_robust(tmp_path):
    sel = tmp_path / "x.sel"
    sel.write_text("# per vertex status\n# 4 vertices\n0\n 1 \n\n2\n1 # trailing comment\n")
    assert C.read_sel(sel).tolist() == [0, 1, 2, 1]
    with pytest.raises(ValueError):
        C.read_sel(sel, n_vertices=5)
    sel.write_text("0\n3\n")
    with pytest.raises(ValueError):
        C.read_sel(sel)
    d = tmp_path / "x.def"
    d.write_text("# 4x4 handle transformation matrix\n1 0 0 2\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    assert np.allclose(C.read_def(d)[:3, 3], [2, 0, 0])
    d.write_text("1 0 0\n")
    with pytest.raises(ValueError):
        C.read_def(d)


@pytest.mark.parametrize("name,ears", [("bunny_grow", 1), ("bunny_grow2", 2)])
def test_bunny_grow(name, ears):
    c = C.get_case(name)
    _check_case(c)
    assert c.settings == {"mode": "grow", "thickness": 0.003}          # growth edit: thin shell
    assert c.fixed.tolist() == [3295]                              # left front foot (sole)
    assert c.landmarks.tolist() == [1271, 1207][:ears]              # left ear tip, right ear tip
    foot = c.vertices[c.fixed[0]]
    assert np.allclose(c.ground_truth, foot + 1.5 * (c.vertices - foot))
    V = c.vertices
    # picks are where they should be: foot near the bottom front, ears near the top
    lo, hi = V.min(0), V.max(0)
    assert V[3295, 1] < lo[1] + 0.02 * (hi - lo)[1] and V[3295, 2] > 0.0
    assert V[1271, 1] == hi[1] and V[1207, 1] > lo[1] + 0.95 * (hi - lo)[1]
    assert M.relative_volume_change(V, c.ground_truth, c.triangles) == pytest.approx(1.5 ** 3 - 1)


def test_bunny_ears():
    c = C.get_case("bunny_ears")
    _check_case(c)
    V = c.vertices
    lo, hi = V.min(0), V.max(0)
    assert c.landmarks.tolist() == [1271, 1207]                     # the same ear tips
    free = np.setdiff1d(np.arange(len(V)), c.fixed)
    assert V[free, 1].min() > lo[1] + 0.8 * (hi - lo)[1]            # only the ears are free
    tips, bases, _ = C.bunny_ears_picks(V, c.triangles)
    for tip, base, target in zip(tips, bases, c.targets):
        chord, moved = V[tip] - V[base].mean(0), target - V[base].mean(0)
        assert np.linalg.norm(moved) == pytest.approx(1.5 * np.linalg.norm(chord))
        turn = np.degrees(np.arccos(chord @ moved / np.linalg.norm(chord) / np.linalg.norm(moved)))
        assert turn == pytest.approx(30.0) and moved[0] < chord[0]  # turned 30 degrees, forward
    ears = c.regions["left ear"], c.regions["right ear"]             # reported regions: the ears
    assert V[ears[0], 2].mean() > V[ears[1], 2].mean() and not np.intersect1d(*ears).size
    assert set(tips.tolist()) <= set(np.concatenate(ears).tolist())
    assert np.isin(free, np.concatenate(ears)).all()                # every free vertex in one


def test_registry():
    assert set(C.QUICK) <= set(C.CASES)
    with pytest.raises(KeyError):
        C.get_case("nope")


def test_cases_carry_no_solver_knobs_but_mode_and_thickness():
    """Every case runs on a mode with the defaults; only the shell thickness may be its own.
    Read from the builders' source so that no mesh is needed: each ``settings=`` literal."""
    import ast

    allowed = {"mode", "thickness", "thickness_start"}
    tree = ast.parse(Path(C.__file__).read_text(encoding="utf-8"))
    literals = [node for node in ast.walk(tree) if isinstance(node, ast.Dict)
                and node.keys and all(isinstance(k, ast.Constant) for k in node.keys)
                and {k.value for k in node.keys} & {"mode", "beta", "damping_l2", "alpha",
                                                    "thickness", "thickness_start"}]
    assert literals, "no case settings found"
    for node in literals:
        keys = {k.value for k in node.keys}
        assert keys <= allowed, (node.lineno, keys - allowed)


def test_suzanne_from_the_repository():
    case = C.get_case("suzanne")
    _check_case(case)
    picks = C.suzanne_picks(case.vertices, case.triangles)
    assert (case.n_vertices, case.n_triangles) == (2012, 3936) and len(picks["loose"]) == 2
    assert case.landmarks.tolist() == [picks["ear"]] and case.fixed.tolist() == [picks["back"]]
    assert case.vertices[picks["ear"], 0] == case.vertices[picks["head"], 0].max()


def _topology(c):
    from plastic_deform.solver.mesh import Topology, check_geometry
    check_geometry(c.vertices, c.triangles)
    return Topology(c.triangles, c.n_vertices)          # raises for non-manifold / misoriented


def _deterministic(name, c):
    again = C.get_case(name)
    for a in ("vertices", "triangles", "landmarks", "targets", "fixed"):
        assert np.array_equal(getattr(c, a), getattr(again, a)), a


def test_checkerboard_setup():
    c = C.get_case("checkerboard")
    _check_case(c)
    _deterministic("checkerboard", c)
    assert (c.n_vertices, c.n_triangles, len(c.fixed), len(c.landmarks)) == (1681, 3200, 160, 25)
    assert np.all(M.boundary_vertices(c.triangles, c.n_vertices)[c.fixed])
    ctr = np.array([0.5, 0.5, 0.0])
    assert np.allclose(np.abs(c.vertices[c.landmarks] - ctr).max(0), [0.05, 0.05, 0.0])
    # targets: the patch rotated by +90 deg about the center, in-plane
    d0, d1 = c.vertices[c.landmarks] - ctr, c.targets - ctr
    assert np.allclose(d1[:, 0], -d0[:, 1]) and np.allclose(d1[:, 1], d0[:, 0])
    assert np.allclose(c.targets[:, 2], 0.0)


def test_gingerman_setup():
    c = C.get_case("gingerman")
    _check_case(c)
    _deterministic("gingerman", c)
    assert _topology(c).n_components == 1
    assert (c.n_vertices, c.n_triangles, len(c.landmarks), len(c.fixed)) == (2642, 5040, 4, 5)
    V = c.vertices
    lo, hi = V.min(0), V.max(0)
    lf, rf, rh, lh = c.landmarks
    assert V[lf, 1] < lo[1] + 0.1 * (hi - lo)[1] and V[rf, 1] < lo[1] + 0.1 * (hi - lo)[1]
    assert V[lf, 0] < V[rf, 0]                                       # two different feet
    assert V[rh, 0] == hi[0] and V[lh, 0] == lo[0]                   # hand tips
    assert np.linalg.norm(V[c.fixed] - (lo + hi) / 2, axis=1).max() < 0.05 * np.ptp(V[:, 1])
    assert np.allclose(c.targets[:, 2], 0.0)                        # planar
    assert np.all(c.targets[:2, 1] < V[[lf, rf], 1] - 0.2 * np.ptp(V[:, 1]))    # feet down
    assert c.targets[2, 1] > V[rh, 1] + 0.1 * np.ptp(V[:, 1])                   # arm raised
    assert np.allclose(c.targets[3], V[lh])
    head = c.regions["head"]                                         # reported region: the head
    assert V[head, 1].max() == hi[1] and V[head, 1].min() > V[[rh, lh], 1].max()
    assert np.ptp(V[head, 0]) < 0.5 * np.ptp(V[:, 0])                # no arm in it


def test_beetle_setup():
    c = C.get_case("beetle")
    _check_case(c)
    _deterministic("beetle", c)
    top = _topology(c)
    assert top.n_components == 1 and c.n_triangles == 3000
    V = c.vertices
    lo, hi = V.min(0), V.max(0)
    assert len(c.landmarks) == 1 and 300 < len(c.fixed) < 800
    h = c.landmarks[0]
    assert abs(V[h, 0]) < 0.03 * np.ptp(V[:, 0]) and V[h, 2] > lo[2] + 0.6 * np.ptp(V[:, 2])
    assert np.allclose(c.targets[0] - V[h], [0, 0, 0.25 * np.ptp(V[:, 2])])
    assert np.all(V[c.fixed, 2] < lo[2] + 0.6 * np.ptp(V[:, 2]))    # nothing fixed at the front


def test_beetle_fig10_setup():
    """The paper's setup: the moved landmark on the bonnet, below and ahead of the window; the
    window landmarks at rest, above the bonnet; the anchors those of the stored beetle case."""
    c = C.get_case("beetle_fig10")
    _check_case(c)
    _deterministic("beetle_fig10", c)
    V = c.vertices
    lo, ext = V.min(0), np.ptp(V, axis=0)
    h, window = c.landmarks[0], c.landmarks[1:]
    assert 50 < len(window) < 120                                    # Table 1: 56 on 941 V
    assert np.allclose(c.targets[0] - V[h], [0, 0, 0.25 * ext[2]])
    assert np.array_equal(c.targets[1:], V[window])                  # held in place
    assert abs(V[h, 0] - (lo[0] + ext[0] / 2)) < 0.03 * ext[0] and V[h, 2] > lo[2] + 0.75 * ext[2]
    assert V[window, 1].min() > V[h, 1] and V[window, 2].max() < V[h, 2]
    stored = C.get_case("beetle")
    assert np.array_equal(np.union1d(c.fixed, window), np.union1d(stored.fixed, window))


def test_armadillo_setup():
    c = C.get_case("armadillo")
    _check_case(c)
    assert (c.n_vertices, c.n_triangles) == (43243, 86482)
    assert (len(c.landmarks), len(c.fixed)) == (1056, 2867)
    V = c.vertices
    assert np.all(V[c.fixed, 1] < V[:, 1].min() + 0.05 * np.ptp(V[:, 1]))
    assert np.all(V[c.landmarks, 0] < V[:, 0].min() + 0.05 * np.ptp(V[:, 0]))
    assert np.allclose(c.targets - V[c.landmarks], [0, 0.2 * np.ptp(V[:, 1]), 0])


def test_armadillo25k_setup():
    c = C.get_case("armadillo25k")
    _check_case(c)
    _deterministic("armadillo25k", c)
    assert c.n_triangles == 25000 and _topology(c).n_components == 1
    V = c.vertices
    assert np.all(V[c.fixed, 1] < V[:, 1].min() + 0.05 * np.ptp(V[:, 1]))
    assert np.allclose(c.targets - V[c.landmarks], [0, 0.2 * np.ptp(V[:, 1]), 0])


def test_surface_landmark_case_measures_its_surface_point():
    case = C.get_case("suzanne_face")
    (face, w), = case.points
    centre = case.vertices[case.triangles[face]].mean(axis=0)
    np.testing.assert_allclose(case.landmark_spec @ case.vertices, [centre], atol=1e-12)
    assert case.landmarks[0] in case.triangles[face]          # its heaviest corner, for reports
    moved = case.vertices.copy()
    moved[case.triangles[face]] += case.targets[0] - centre   # the face carried onto its target
    assert M.landmark_error_diag100(moved, case.landmark_spec, case.targets, case.vertices)[0] < 1e-9
    assert M.landmark_error_diag100(moved, case.landmarks, case.targets, case.vertices)[0] > 1.0


def test_paper_cases_ask_for_the_accuracy_table_1_reports():
    from plastic_deform.solver import Settings

    assert C.LANDMARK_TOLERANCE == Settings().landmark_tolerance
    asked = {name: C.get_case(name).settings.get("landmark_tolerance")
             for name in ("cylinder", "cactus", "bar", "sphere")}
    assert asked == {"cylinder": 0.01, "cactus": 0.05, "bar": None, "sphere": None}
