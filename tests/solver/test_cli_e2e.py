"""End-to-end: the real ``python -m plastic_deform.solver solve`` in a subprocess."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plastic_deform.solver.mesh import read_mesh, write_obj

SOLVER_DIR = Path(__file__).resolve().parents[2] / "solver"
pytestmark = pytest.mark.skipif(
    not (SOLVER_DIR / "api.py").is_file(), reason="solver/api.py (the solver API) not written yet"
)

REPORT_KEYS = {"iterations", "landmark_error_diag100", "total_seconds", "backend", "converged", "cancelled"}
ITERATION_KEYS = {"index", "objective", "landmark_rms", "landmark_max", "step", "seconds"}


def quad_grid(n):
    """n x n quads on the unit square, (n+1)^2 vertices, row-major in x."""
    x, y = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1), indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    quads = [[i * (n + 1) + j, (i + 1) * (n + 1) + j, (i + 1) * (n + 1) + j + 1, i * (n + 1) + j + 1]
             for i in range(n) for j in range(n)]
    return v, quads


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "plastic_deform.solver", "solve", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


@pytest.fixture
def grid_case(tmp_path):
    n = 6
    v, quads = quad_grid(n)
    mesh = tmp_path / "grid.obj"
    write_obj(mesh, v, quads)
    corner = (n + 1) ** 2 - 1  # (1, 1, 0)
    fixed = list(range(2 * (n + 1)))  # two columns clamped: no rigid rotation reaches the target
    lm = tmp_path / "lm.json"
    lm.write_text(json.dumps({"landmarks": [{"vertex": corner, "target": [1.0, 1.0, 0.15]}],
                              "fixed": fixed, "settings": {"max_iters": 3}}))
    return dict(dir=tmp_path, v=v, quads=quads, mesh=mesh, lm=lm, corner=corner, fixed=fixed)


def test_solve_grid(grid_case):
    c = grid_case
    out, report = c["dir"] / "out.obj", c["dir"] / "report.json"
    proc = run_cli(c["mesh"], c["lm"], "-o", out, "--report", report, "--backend", "python")
    assert proc.returncode == 0, proc.stderr
    iter_lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("iter ")]
    rep = json.loads(report.read_text())
    assert REPORT_KEYS <= set(rep), sorted(rep)
    its = rep["iterations"]
    assert 2 <= len(its) <= 3 + 1  # index 0 is the start, --max-iters 3 from the JSON settings
    assert all(ITERATION_KEYS <= set(it) for it in its)
    assert len(iter_lines) == len(its)
    assert its[-1]["landmark_rms"] < 0.5 * its[0]["landmark_rms"]
    assert rep["backend"] == "python" and rep["settings"]["max_iters"] == 3
    # same faces, line for line; same vertex count; anchors stay, the corner moves up
    face_lines = lambda p: [ln for ln in p.read_text().splitlines() if ln.startswith("f ")]
    assert face_lines(out) == face_lines(c["mesh"])
    v2, polys2 = read_mesh(out)
    assert v2.shape == c["v"].shape and [p.tolist() for p in polys2] == c["quads"]
    np.testing.assert_allclose(v2[c["fixed"]], c["v"][c["fixed"]], atol=1e-9)
    assert v2[c["corner"], 2] > 0.1  # bent up towards z = 0.15
    assert np.isfinite(v2).all()


def test_nan_target_exit_2(grid_case):
    c = grid_case
    c["lm"].write_text('{"landmarks": [{"vertex": 3, "target": [NaN, 0, 0]}], "fixed": [0]}')
    out, report = c["dir"] / "out.obj", c["dir"] / "report.json"
    proc = run_cli(c["mesh"], c["lm"], "-o", out, "--report", report)
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "non-finite" in lines[0], proc.stderr
    assert not out.exists() and not report.exists()


def test_bad_mesh_exit_2(grid_case):
    """A mesh error found by solve() itself (inconsistent orientation): one line, nothing written."""
    c = grid_case
    v, quads = c["v"], [list(q) for q in c["quads"]]
    quads[4] = quads[4][::-1]  # flip one quad
    write_obj(c["mesh"], v, quads)
    out = c["dir"] / "out.obj"
    proc = run_cli(c["mesh"], c["lm"], "-o", out)
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "orientation" in lines[0], proc.stderr
    assert not out.exists()


def test_settings_against_real_api():
    from plastic_deform.solver import Settings
    from plastic_deform.solver import cli

    flags = {"alpha": 2.0, "beta": None, "thickness": 0.02, "max_iters": 5, "backend": "python"}
    s = cli.make_settings({"beta": 0, "poisson": 0.25, "alpha": 7.0}, flags)
    assert (s.alpha, s.beta, s.thickness, s.max_iters, s.backend, s.poisson) == (2.0, 0, 0.02, 5, "python", 0.25)
    for name in cli.FLAG_SETTINGS.values():  # every command-line flag maps to a real setting
        assert name in Settings.field_names()
    with pytest.raises(cli.InputError, match="unknown settings: h"):
        cli.make_settings({"h": 0.01}, {})
    with pytest.raises(cli.InputError, match="setting 'prealign' must be a bool"):
        cli.make_settings({"prealign": 1}, {})


def test_ctrl_c_returns_best_iterate(repo_root, tmp_path):
    """SIGINT after the first iteration: the solve stops, the best iterate is written, exit 130."""
    import signal
    import time

    out, report = tmp_path / "out.obj", tmp_path / "report.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "plastic_deform.solver", "solve", str(repo_root / "tools/demo/bunny.off"),
         str(repo_root / "tools/demo/bunny_grow.json"), "-o", str(out), "--report", str(report)],
        stderr=subprocess.PIPE, text=True)
    start = time.perf_counter()
    lines = []
    for line in proc.stderr:
        lines.append(line)
        if line.startswith("iter "):
            proc.send_signal(signal.SIGINT)
            break
    rest = proc.communicate(timeout=120)[1]
    elapsed = time.perf_counter() - start
    assert proc.returncode == 130, "".join(lines) + rest
    assert "interrupt: stopping" in rest
    rep = json.loads(report.read_text())
    assert rep["cancelled"] is True and rep["converged"] is False
    v, polys = read_mesh(out)
    assert v.shape == (3485, 3) and len(polys) == 6966 and np.isfinite(v).all()
    assert elapsed < 60


def test_mode_falloff_and_protect_reach_the_solver(grid_case):
    """``--mode``/``--falloff`` and the JSON's ``protect`` change what the solve may change."""
    c = grid_case
    data = json.loads(c["lm"].read_text())
    half = [v for v in range(len(c["v"])) if c["v"][v, 0] > 0.5]    # the half with the corner
    data["protect"] = [[v, 1.0] for v in half if v != c["corner"]]
    c["lm"].write_text(json.dumps(data))
    out, report = c["dir"] / "out.obj", c["dir"] / "report.json"
    proc = run_cli(c["mesh"], c["lm"], "-o", out, "--report", report, "--mode", "grow",
                   "--falloff", "0.5", "--backend", "python")
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(report.read_text())
    assert rep["settings"]["mode"] == "grow" and rep["settings"]["falloff"] == 0.5
    # Only the unprotected strip between the anchors and the protected half may bend, so the
    # protected half moves as a rigid piece: its distances to the corner keep their rest values.
    v2, _ = read_mesh(out)
    rest = np.linalg.norm(c["v"][half] - c["v"][c["corner"]], axis=1)
    now = np.linalg.norm(v2[half] - v2[c["corner"]], axis=1)
    np.testing.assert_allclose(now, rest, atol=3e-3)  # held by a bias, not frozen: 0.2% here
    assert v2[c["corner"], 2] > 0.05


@pytest.mark.parametrize("args, settings, protect, message", [
    (["--falloff", "-1"], {}, None, "falloff"),
    ([], {"mode": "sculpt"}, None, "unknown mode"),
    ([], {}, [[0, 2.0]], r"\[0, 1\]"),
    ([], {}, [[10 ** 6, 1.0]], "vertex indices"),
    ([], {}, "all", "protect"),
])
def test_bad_locality_input_exit_2(grid_case, args, settings, protect, message):
    c = grid_case
    data = json.loads(c["lm"].read_text())
    data["settings"].update(settings)
    if protect is not None:
        data["protect"] = protect
    c["lm"].write_text(json.dumps(data))
    out = c["dir"] / "out.obj"
    proc = run_cli(c["mesh"], c["lm"], "-o", out, *args)
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert re.search(message, lines[0]), lines[0]
    assert not out.exists()


def test_a_face_landmark_solves_end_to_end(grid_case):
    """{"face", "barycentric", "target"} beside a vertex landmark: the surface point reaches its
    target (faces count the fan triangles, two per quad: [a, b, c], [a, c, d])."""
    c = grid_case
    quad = c["quads"][-1]                                   # the corner quad
    triangle, bary = 2 * (len(c["quads"]) - 1) + 1, [0.2, 0.3, 0.5]
    corners = [quad[0], quad[2], quad[3]]
    target = (np.array(bary) @ c["v"][corners] + [0.0, 0.0, 0.1]).tolist()
    held = 3 * 7 + 3                                       # a vertex landmark kept at rest
    c["lm"].write_text(json.dumps({
        "landmarks": [{"face": triangle, "barycentric": bary, "target": target},
                      {"vertex": held, "target": c["v"][held].tolist()}],
        "fixed": c["fixed"], "settings": {"max_iters": 30}}))
    out, report = c["dir"] / "out.obj", c["dir"] / "report.json"
    proc = run_cli(c["mesh"], c["lm"], "-o", out, "--report", report, "--backend", "python")
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(report.read_text())
    assert rep["landmark_error_diag100"] <= 0.1, rep["stop_reason"]
    v2, _ = read_mesh(out)
    reached = np.array(bary) @ v2[corners]
    diag = np.linalg.norm(np.ptp(c["v"], axis=0))
    assert np.linalg.norm(reached - target) * 100 / diag <= 0.1
    np.testing.assert_allclose(v2[c["fixed"]], c["v"][c["fixed"]], atol=1e-9)


def test_a_bad_face_landmark_exit_2(grid_case):
    c = grid_case
    c["lm"].write_text(json.dumps({"landmarks": [
        {"face": 3, "barycentric": [0.2, 0.3, float("nan")], "target": [0, 0, 0]}], "fixed": [0]}))
    out = c["dir"] / "out.obj"
    proc = run_cli(c["mesh"], c["lm"], "-o", out)
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and "non-finite barycentric weights: #0 (face 3)" in lines[0], proc.stderr
    assert not out.exists()


def test_a_face_anchor_holds_end_to_end(grid_case):
    """{"face", "barycentric"} in "fixed": the point stays where it is while the corner moves,
    through the JSON file and the OBJ written with round-trip precision."""
    c = grid_case
    triangle, bary = 2 * 24 + 1, [1 / 3, 1 / 3, 1 / 3]       # the second triangle of quad 24
    quad = c["quads"][24]
    corners = [quad[0], quad[2], quad[3]]
    rest = np.array(bary) @ c["v"][corners]
    c["lm"].write_text(json.dumps({
        "landmarks": [{"vertex": c["corner"], "target": [1.0, 1.0, 0.15]}],
        "fixed": c["fixed"] + [{"face": triangle, "barycentric": bary}], "settings": {"max_iters": 5}}))
    out = c["dir"] / "out.obj"
    proc = run_cli(c["mesh"], c["lm"], "-o", out, "--backend", "python")
    assert proc.returncode == 0, proc.stderr
    v2, _ = read_mesh(out)
    diag = np.linalg.norm(np.ptp(c["v"], axis=0))
    assert np.linalg.norm(np.array(bary) @ v2[corners] - rest) <= 1e-9 * diag
    assert np.abs(v2[corners] - c["v"][corners]).max() > 1e-4      # its corners did move
    assert v2[c["corner"], 2] > 0.05
