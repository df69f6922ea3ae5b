"""Command line (solver/cli.py): argument and JSON handling, error paths, outputs.

In-process tests substitute a tiny fake for ``cli.solve``, so they test the
command line alone; test_cli_e2e.py runs the real solver in a subprocess.
"""

import io
import json
import signal
import subprocess
import sys

import numpy as np
import pytest

from plastic_deform.solver import PlasticState, Settings, SolveResult, cli
from plastic_deform.solver.gauss_newton import Iteration
from plastic_deform.solver.errors import MeshError
from plastic_deform.solver.mesh import read_mesh, write_obj

REPORT_KEYS = {"iterations", "landmark_error_diag100", "total_seconds", "backend", "converged", "cancelled"}
ITERATION_KEYS = {"index", "objective", "landmark_rms", "landmark_max", "step", "seconds"}


# ---------------------------------------------------------------------------------------------
# a fake solve (test only): the real Settings and SolveResult, no solver


class FakeAPI:
    def __init__(self, raise_error=None, bad_vertices=False, interrupts=0):
        self.calls = []
        self.raise_error = raise_error
        self.bad_vertices = bad_vertices
        self.interrupts = interrupts  # simulated Ctrl-C presses during the first iteration

    def solve(self, vertices, triangles, landmarks, targets, fixed=(), settings=None, progress=None,
              cancel=None, warm_start=None, weights=None):
        self.calls.append(dict(vertices=vertices, triangles=triangles, landmarks=landmarks,
                               targets=targets, fixed=fixed, settings=settings, weights=weights))
        if self.raise_error is not None:
            raise self.raise_error
        out = np.array(vertices, dtype=float)
        out[landmarks] = targets
        its = [Iteration(i, 1.0 / (i + 1), 0.1, np.float64(0.2), 1.0, 0.01) for i in range(3)]

        def result(n, cancelled=False):
            return SolveResult(out, PlasticState.identity(len(triangles)), its[:n], not cancelled,
                               cancelled, "cancelled" if cancelled else "landmark tolerance",
                               ["3 vertices unreferenced"], 0.1, 0.5, "python", settings)

        for i, it in enumerate(its):
            progress(it, out)
            for _ in range(self.interrupts if i == 0 else 0):
                signal.raise_signal(signal.SIGINT)
            if cancel is not None and cancel.is_set():
                return result(i + 1, cancelled=True)
        if self.bad_vertices:
            out[0, 0] = np.nan
        return result(len(its))


@pytest.fixture
def fake(monkeypatch):
    api = FakeAPI()
    monkeypatch.setattr(cli, "solve", api.solve)
    return api


def quad_grid(nx, ny):
    x, y = np.meshgrid(np.arange(nx + 1.0), np.arange(ny + 1.0), indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1) / max(nx, ny)
    quads = [[i * (ny + 1) + j, (i + 1) * (ny + 1) + j, (i + 1) * (ny + 1) + j + 1, i * (ny + 1) + j + 1]
             for i in range(nx) for j in range(ny)]
    return v, quads


@pytest.fixture
def case(tmp_path):
    v, quads = quad_grid(3, 3)  # 16 vertices, 9 quads
    mesh = tmp_path / "grid.obj"
    write_obj(mesh, v, quads)
    data = {
        "landmarks": [{"vertex": 15, "target": [1.2, 1.1, 0.3]}],
        "fixed": [0, 1, 4],
        "settings": {"alpha": 2.0, "beta": 0.5, "max_iters": 7},
    }
    lm = tmp_path / "lm.json"
    lm.write_text(json.dumps(data))
    return dict(dir=tmp_path, mesh=mesh, lm=lm, data=data, v=v, quads=quads,
                out=tmp_path / "out.obj", report=tmp_path / "report.json")


def run(argv):
    err = io.StringIO()
    code = cli.main([str(a) for a in argv], err=err)
    return code, err.getvalue()


def write_json(case, data=None, text=None):
    case["lm"].write_text(text if text is not None else json.dumps(data))


def assert_failed(case, code, err, pattern):
    assert code == 2
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ")
    assert pattern in lines[0], lines[0]
    assert not case["out"].exists() and not case["report"].exists()
    assert not list(case["dir"].glob(".*.tmp")), "temporary file left behind"


# ---------------------------------------------------------------------------------------------
# success paths


def test_solve_writes_mesh_and_report(case, fake):
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["out"], "--report", case["report"],
                     "--beta", "0", "--backend", "python"])
    assert code == 0, err
    (call,) = fake.calls
    # triangulated quads, landmarks and anchors as arrays
    assert call["triangles"].shape == (18, 3)
    assert list(call["landmarks"]) == [15] and call["targets"].tolist() == [[1.2, 1.1, 0.3]]
    assert list(call["fixed"]) == [0, 1, 4]
    assert call["weights"] is None
    # JSON settings, overridden by flags
    s = call["settings"]
    assert (s.alpha, s.beta, s.max_iters, s.backend, s.thickness) == (2.0, 0.0, 7, "python", 0.01)
    # same polygons (quads, not triangles), deformed vertices
    v2, polys2 = read_mesh(case["out"])
    assert [p.tolist() for p in polys2] == case["quads"]
    expected = case["v"].copy()
    expected[15] = [1.2, 1.1, 0.3]
    np.testing.assert_array_equal(v2, expected)
    out_lines = case["out"].read_text().splitlines()
    assert sum(ln.startswith("f ") for ln in out_lines) == 9
    report = json.loads(case["report"].read_text())
    assert REPORT_KEYS <= set(report)
    assert len(report["iterations"]) == 3 and ITERATION_KEYS <= set(report["iterations"][0])
    assert report["stop_reason"] == "landmark tolerance"
    assert report["settings"]["beta"] == 0.0 and report["settings"]["alpha"] == 2.0
    assert (report["n_vertices"], report["n_triangles"], report["n_polygons"]) == (16, 18, 9)
    assert report["messages"] == ["3 vertices unreferenced"]
    # one progress line per iteration on stderr
    assert len([ln for ln in err.splitlines() if ln.startswith("iter ")]) == 3
    assert "converged" in err.splitlines()[-1]
    assert not list(case["dir"].glob(".*.tmp"))


def test_quiet(case, fake):
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["out"], "--quiet"])
    assert code == 0 and err == ""
    assert case["out"].exists() and not case["report"].exists()


def test_defaults_and_weights(case, fake):
    data = {"landmarks": [{"vertex": 15, "target": [1, 1, 0], "weight": 3},
                          {"vertex": 12, "target": [0, 1, 0.5]}]}
    write_json(case, data)
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["out"]])
    assert code == 0, err
    (call,) = fake.calls
    assert call["settings"] == Settings()
    assert call["weights"].tolist() == [3.0, 1.0]
    assert list(call["fixed"]) == []


def test_unknown_keys_warn(case, fake):
    data = dict(case["data"], comment="made by hand")
    data["landmarks"] = [{"vertex": 15, "target": [1, 1, 0], "name": "corner"}]
    write_json(case, data)
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["out"]])
    assert code == 0
    assert "warning: " in err and "'comment'" in err and "'name'" in err


def test_off_input_and_output(case, fake, meshes):
    bunny = meshes / "libigl_tutorial_data/bunny.off"
    write_json(case, {"landmarks": [{"vertex": 10, "target": [0, 0, 0]}], "fixed": [0]})
    out = case["dir"] / "out.off"
    code, err = run(["solve", bunny, case["lm"], "-o", out, "-q"])
    assert code == 0, err
    v, polys = read_mesh(out)
    v0, polys0 = read_mesh(bunny)
    assert len(v) == len(v0) and np.array_equal(np.array(polys), np.array(polys0))


def test_overwrites_existing_output(case, fake):
    case["out"].write_text("old\n")
    code, _ = run(["solve", case["mesh"], case["lm"], "-o", case["out"], "-q"])
    assert code == 0 and case["out"].read_text().startswith("v ")


# ---------------------------------------------------------------------------------------------
# bad input: one line, exit 2, nothing written


@pytest.mark.parametrize(
    "data, pattern",
    [
        ({"landmarks": [{"vertex": 15, "target": [1, 1, 0]}], "settings": {"alpah": 1}},
         "unknown settings: alpah; valid: alpha, alpha_min"),
        ({"landmarks": [{"vertex": 15, "target": [1, 1, 0]}], "settings": {"alpha": "big"}},
         "setting 'alpha' must be a float"),
        ({"landmarks": [{"vertex": 15, "target": [1, 1, 0]}], "settings": {"max_iters": 2.5}},
         "setting 'max_iters' must be a int"),
        ({"landmarks": [{"vertex": 15, "target": [1, 1, 0]}], "settings": {"alpha": -1}},
         "setting 'alpha' must be a number >= 0"),
        ({"landmarks": [{"vertex": 15, "target": [1, 1, 0]}], "settings": [1]},
         "\"settings\" must be an object"),
        ({"fixed": [1]}, "missing \"landmarks\""),
        ([1, 2], "expected a JSON object"),
        ({"landmarks": {"vertex": 1}}, "\"landmarks\" must be a list"),
        ({"landmarks": [[15, 1, 1, 0]]}, "landmarks[0]: expected an object"),
        ({"landmarks": [{"vertex": 15}]}, "landmarks[0]: needs \"vertex\" and \"target\""),
        ({"landmarks": [{"vertex": "15", "target": [1, 1, 0]}]}, "landmarks[0].vertex must be an integer"),
        ({"landmarks": [{"vertex": 1.0, "target": [1, 1, 0]}]}, "landmarks[0].vertex must be an integer"),
        ({"landmarks": [{"vertex": 15, "target": [1, 1]}]}, "landmarks[0].target must be a list of 3 numbers"),
        ({"landmarks": [{"vertex": 15, "target": [1, 1, 0], "weight": "x"}]}, "weight must be a number"),
        ({"landmarks": [{"vertex": 15, "target": [1, 1, 0]}], "fixed": [0.5]},
         "fixed[0]: expected a vertex index or {\"face\""),
        ({"landmarks": [{"vertex": 15, "target": [1, 1, 0]}], "fixed": 3}, "\"fixed\" must be a list"),
        ({"landmarks": [{"vertex": 15, "target": [1, 1, 0]}], "fixed": [{"face": 2, "barycentric": [1, 0]}]},
         "fixed[0].barycentric must be a list of 3 numbers"),
        ({"landmarks": [{"vertex": 15, "target": [1, 1, 0]}], "fixed": [{"face": 99, "barycentric": [1, 0, 0]}]},
         "surface anchors with face index out of range 0..17: anchor #0 (face 99)"),
        ({"landmarks": []}, "nothing to solve for"),
        ({"landmarks": [], "fixed": [0]}, "no landmarks"),
        ({"landmarks": [{"vertex": 16, "target": [1, 1, 0]}]}, "landmarks with vertex index out of range 0..15"),
        ({"landmarks": [{"vertex": 15, "target": [1, 1, 0]}], "fixed": [15]},
         "vertex 15 is both a landmark and fixed"),
        ({"landmarks": [{"vertex": 15, "target": [1, 1, 0]}, {"vertex": 15, "target": [1, 1, 1]}]},
         "more than once with different targets"),
        ({"landmarks": [{"face": 2, "target": [1, 1, 0]}]},
         "landmarks[0]: needs \"face\", \"barycentric\" and \"target\""),
        ({"landmarks": [{"face": "2", "barycentric": [1, 0, 0], "target": [1, 1, 0]}]},
         "landmarks[0].face must be an integer"),
        ({"landmarks": [{"face": 2, "barycentric": [1, 0], "target": [1, 1, 0]}]},
         "landmarks[0].barycentric must be a list of 3 numbers"),
        ({"landmarks": [{"vertex": 15, "target": [1, 1, 0]},
                        {"face": 99, "barycentric": [1, 0, 0], "target": [1, 1, 0]}]},
         "surface landmarks with face index out of range 0..17: #1 (face 99)"),
        ({"landmarks": [{"face": 2, "barycentric": [0.5, 0.5, 0.5], "target": [1, 1, 0]}]},
         "surface landmarks with barycentric weights not summing to 1"),
        ({"landmarks": [{"face": 2, "barycentric": [1.5, -0.5, 0], "target": [1, 1, 0]}]},
         "surface landmarks with negative barycentric weights: #0 (face 2)"),
    ],
)
def test_bad_landmarks_json(case, fake, data, pattern):
    write_json(case, data)
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["out"], "--report", case["report"]])
    assert_failed(case, code, err, pattern)
    if "setting" not in pattern:
        assert fake.calls == []  # rejected before the solve


def test_nan_target(case, fake):
    write_json(case, text='{"landmarks": [{"vertex": 15, "target": [NaN, 1, 0]}]}')
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["out"], "--report", case["report"]])
    assert_failed(case, code, err, "non-finite targets")
    assert fake.calls == []


def test_invalid_json(case, fake):
    write_json(case, text='{"landmarks": [\n  {"vertex": 15 "target": [1, 1, 0]}]}')
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["out"]])
    assert_failed(case, code, err, "lm.json:2:17: invalid JSON")


def test_missing_files(case, fake):
    code, err = run(["solve", case["dir"] / "nope.obj", case["lm"], "-o", case["out"]])
    assert_failed(case, code, err, "cannot read mesh")
    code, err = run(["solve", case["mesh"], case["dir"] / "nope.json", "-o", case["out"]])
    assert_failed(case, code, err, "cannot read landmarks")
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["dir"] / "no" / "out.obj"])
    assert_failed(case, code, err, "does not exist")
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["out"], "--report", case["dir"] / "no" / "r.json"])
    assert_failed(case, code, err, "does not exist")
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["dir"] / "out.stl"])
    assert_failed(case, code, err, "must end in .obj")


def test_malformed_mesh(case, fake):
    case["mesh"].write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 5\n")
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["out"]])
    assert_failed(case, code, err, "grid.obj:4: face index 5 out of range")


def test_solver_error_writes_nothing(case, monkeypatch):
    api = FakeAPI(raise_error=MeshError("2 non-manifold edges: (0, 1), (1, 2)", edges=[[0, 1], [1, 2]]))
    monkeypatch.setattr(cli, "solve", api.solve)
    case["out"].write_text("old\n")
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["out"], "--report", case["report"]])
    assert code == 2 and err.splitlines() == ["error: 2 non-manifold edges: (0, 1), (1, 2)"]
    assert case["out"].read_text() == "old\n"  # untouched
    assert not case["report"].exists()


def test_solver_returning_nan_writes_nothing(case, monkeypatch):
    api = FakeAPI(bad_vertices=True)
    monkeypatch.setattr(cli, "solve", api.solve)
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["out"], "-q", "--report", case["report"]])
    assert_failed(case, code, err, "non-finite")


def test_interrupt(case, monkeypatch):
    api = FakeAPI(raise_error=KeyboardInterrupt())
    monkeypatch.setattr(cli, "solve", api.solve)
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["out"], "-q"])
    assert code == 130 and err.strip() == "error: interrupted; nothing written"
    assert not case["out"].exists()


def test_ctrl_c_cancels_and_writes_best_iterate(case, monkeypatch):
    api = FakeAPI(interrupts=1)
    monkeypatch.setattr(cli, "solve", api.solve)
    before = signal.getsignal(signal.SIGINT)
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["out"], "--report", case["report"]])
    assert code == 130
    assert "interrupt: stopping" in err and "cancelled" in err.splitlines()[-1]
    report = json.loads(case["report"].read_text())
    assert report["cancelled"] is True and len(report["iterations"]) == 1
    assert case["out"].exists()
    assert signal.getsignal(signal.SIGINT) is before  # handler restored


def test_second_ctrl_c_aborts(case, monkeypatch):
    api = FakeAPI(interrupts=2)
    monkeypatch.setattr(cli, "solve", api.solve)
    code, err = run(["solve", case["mesh"], case["lm"], "-o", case["out"], "--report", case["report"]])
    assert code == 130 and err.splitlines()[-1] == "error: interrupted; nothing written"
    assert not case["out"].exists() and not case["report"].exists()


@pytest.mark.parametrize(
    "argv, pattern",
    [
        (["solve", "m.obj", "l.json"], "-o/--output"),
        (["solve", "m.obj", "l.json", "-o", "x.obj", "--alpha", "abc"], "--alpha"),
        (["solve", "m.obj", "l.json", "-o", "x.obj", "--backend", "cuda"], "--backend"),
        (["frobnicate"], "invalid choice"),
        ([], "required"),
    ],
)
def test_argument_errors(capsys, argv, pattern):
    with pytest.raises(SystemExit) as info:
        cli.main(argv)
    assert info.value.code == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and pattern in lines[0], lines


def test_module_help_runs():
    proc = subprocess.run([sys.executable, "-m", "plastic_deform.solver", "solve", "--help"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    for flag in ("--report", "--backend", "--alpha", "--beta", "--thickness", "--max-iters", "--quiet"):
        assert flag in proc.stdout


def test_demo_landmarks_reproducible(repo_root):
    """tools/demo/bunny_grow.json is what tools/make_demo_landmarks.py generates (Fig. 17c)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_demo_landmarks", repo_root / "tools" / "make_demo_landmarks.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    v, polys = read_mesh(repo_root / "tools" / "demo" / "bunny.off")
    assert v.shape == (3485, 3) and len(polys) == 6966
    data, anchor, ear = mod.grow_landmarks(v, 1.5)
    assert json.loads((repo_root / "tools" / "demo" / "bunny_grow.json").read_text()) == data
    # anchor on the base (lowest y), ear tip the highest point; target = 1.5x about the anchor
    assert v[anchor, 1] == v[:, 1].min() and v[ear, 1] == v[:, 1].max()
    np.testing.assert_allclose(data["landmarks"][0]["target"], v[anchor] + 1.5 * (v[ear] - v[anchor]))
    assert data["fixed"] == [anchor] and data["settings"] == {"mode": "grow"}
    lm, tg, fx, w, settings, protect, warnings = cli.parse_landmarks(data)
    assert warnings == []
