"""bench/run.py and bench/summarize.py end to end with a fake solver module (no real solve)."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

FAKE = '''
import dataclasses, time
import numpy as np

@dataclasses.dataclass
class Settings:
    alpha: float = 1.0
    beta: float = 0.01
    max_iters: int = 20
    backend: str = "auto"

@dataclasses.dataclass
class Iteration:
    index: int
    objective: float
    landmark_rms: float
    landmark_max: float
    step: float
    seconds: float

class Result:
    pass

def solve(vertices, triangles, landmarks, targets, fixed=(), settings=None, progress=None):
    x = np.array(vertices, float)
    its = []
    for k in range(1, 4):
        x[landmarks] += (targets - x[landmarks]) * 0.5
        d = np.linalg.norm(x[landmarks] - targets, axis=1)
        it = Iteration(k, float((d ** 2).sum()), float(np.sqrt((d ** 2).mean())), float(d.max()), 1.0, 0.01)
        its.append(it)
        if progress:
            progress(it, x)
    r = Result()
    r.vertices, r.iterations, r.converged, r.total_seconds = x, its, True, 0.03
    r.backend, r.landmark_error_diag100 = "fake", 0.0
    r.timings = {"assembly": 0.01, "solves": 0.02}
    return r
'''


def test_run_quick_subset_with_fake_solver(tmp_path):
    (tmp_path / "fake_solver_api.py").write_text(FAKE)
    out = tmp_path / "results"
    env = dict(os.environ, BENCH_SOLVER_MODULE="fake_solver_api",
               PYTHONPATH=os.pathsep.join([str(tmp_path), str(ROOT)]))
    cmd = [sys.executable, str(ROOT / "bench" / "run.py"), "--cases", "squarespike,sphere", "--save-vertices",
           "--backend", "python", "--out", str(out), "--set", "max_iters=3", "--methods", "ours"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "squarespike: it 3" in proc.stderr                 # progress bar lines
    d = json.loads((out / "squarespike.json").read_text())
    assert d["status"] == "ok" and d["iterations"] == 3 and d["backend"] == "fake"
    assert d["settings"]["max_iters"] == 3 and d["settings"]["backend"] == "python"
    assert (d["n_vertices"], d["n_triangles"], d["n_landmarks"]) == (441, 800, 1)
    assert abs(d["seconds_per_iteration"] - 0.01) < 1e-12
    assert abs(d["ratio_seconds_per_iteration_to_paper"] - 0.01 / 0.7) < 1e-12
    # landmark moved 7/8 of 0.3 -> error 0.3/8 on a diag-sqrt(2) plate, scaled to 100
    assert abs(d["landmark_error_diag100"]["max"] - 100 * 0.3 / 8 / 2 ** 0.5) < 1e-9
    assert d["peak_memory_mb"] > 10 and d["timings"] == {"assembly": 0.01, "solves": 0.02}
    assert d["metrics"]["self_intersections"] == 0 and "curvature_change" in d["metrics"]
    assert d["machine"]["numpy"] and d["paper_row"]["seconds_per_iteration"] == 0.7
    assert (out / "squarespike.vertices.npy").is_file()
    s = json.loads((out / "sphere.json").read_text())
    assert "relative_volume_change" in s["metrics"]            # closed mesh
    # The volume along the path: the fake moves the landmarks halfway at each iteration.
    volumes = [h["relative_volume_change"] for h in s["iteration_history"]]
    assert len(volumes) == 3 and volumes[-1] == s["metrics"]["relative_volume_change"]
    assert len(set(volumes)) == 3
    assert all("relative_volume_change" not in h for h in d["iteration_history"])  # a sheet
    summary = (out / "SUMMARY.md").read_text()
    assert "| squarespike | 441 / 800 |" in summary and "Timing breakdown" in summary


def test_run_records_solver_errors(tmp_path):
    (tmp_path / "fake_solver_api.py").write_text(FAKE.replace("x = np.array(vertices, float)",
                                                              "raise RuntimeError('boom')"))
    out = tmp_path / "results"
    env = dict(os.environ, BENCH_SOLVER_MODULE="fake_solver_api",
               PYTHONPATH=os.pathsep.join([str(tmp_path), str(ROOT)]))
    cmd = [sys.executable, str(ROOT / "bench" / "run.py"), "--cases", "squarespike", "--out", str(out),
           "--methods", "ours"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    d = json.loads((out / "squarespike.json").read_text())
    assert d["status"] == "error" and "boom" in d["error"]
    assert "**error**" in (out / "SUMMARY.md").read_text()


def test_readme_table_marks_rows_from_an_earlier_commit():
    from bench import summarize

    def row(case, commit):
        started = {"old": "2026-12-01T10:00:00+00:00", "new": "2026-12-02T10:00:00+00:00"}[commit]
        return {"case": case, "status": "ok", "n_vertices": 4, "git": {"commit": commit},
                "started": started, "settings": {"mode": "edit"},
                "landmark_error_diag100": {"max": 0.1}, "seconds_per_iteration": 1.0, "metrics": {}}

    lines = summarize.readme_markdown([row("a", "new"), row("b", "old"), row("c", "new")])
    assert lines[2].startswith("| a |") and lines[4].startswith("| c |")
    assert lines[3].startswith("| b † |") and lines[-1].startswith("† ")
    # The newest run's rows are the current ones even when most rows are older.
    lines = summarize.readme_markdown([row("a", "old"), row("b", "old"), row("c", "new")])
    assert lines[2].startswith("| a † |") and lines[3].startswith("| b † |")
    assert lines[4].startswith("| c |")
    assert not summarize.readme_markdown([row("a", "new")])[-1].startswith("†")
    summary = summarize.summary_markdown([row("a", "new"), row("b", "old")])
    assert "new: a" in summary and "old: b" in summary


def test_readme_table_does_not_mark_rows_whose_solver_is_unchanged(tmp_path, monkeypatch):
    from bench import summarize

    def git(*args):
        out = subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True,
                             text=True, env=dict(os.environ, GIT_AUTHOR_NAME="t", GIT_AUTHOR_EMAIL="t@t",
                                                 GIT_COMMITTER_NAME="t", GIT_COMMITTER_EMAIL="t@t"))
        return out.stdout.strip()

    def commit(path, text):
        (tmp_path / path).parent.mkdir(exist_ok=True)
        (tmp_path / path).write_text(text)
        git("add", "-A")
        git("commit", "-q", "-m", path)
        return git("rev-parse", "--short", "HEAD")

    git("init", "-q")
    solver_a = commit("solver/a.py", "1")
    docs = commit("docs/a.md", "notes")            # a later commit that leaves solver/ alone
    solver_b = commit("solver/a.py", "2")
    monkeypatch.setattr(summarize, "ROOT", tmp_path)
    assert not summarize.solver_changed({"commit": solver_a}, docs)
    assert summarize.solver_changed({"commit": solver_a}, solver_b)
    assert summarize.solver_changed({"commit": "unknown"}, docs)
    assert summarize.solver_changed({}, docs)


def test_summary_lists_each_named_region_for_every_method():
    from bench import summarize

    ear = {"left ear": {"mean": 2.15, "total": 2.2, "faces": 10}}
    d = {"case": "ears", "status": "ok", "metrics": {"region_area_ratio": ear},
         "peers": {"arap": {"status": "ok", "metrics": {"region_area_ratio":
                                                        {"left ear": {"mean": 1.5, "total": 1.4}}}},
                   "laplacian": {"status": "failed"}}}
    lines = summarize.region_markdown([d, {"case": "plain", "status": "ok", "metrics": {}}])
    rows = [line for line in lines if line.startswith("| ears |")]
    assert rows == ["| ears | left ear | 2.15 / 2.2 | 1.5 / 1.4 | - | - | - |"]
    assert not any(line.startswith("| plain |") for line in lines)
    assert summarize.region_markdown([{"case": "plain", "status": "ok", "metrics": {}}]) == []
