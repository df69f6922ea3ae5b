"""Run the solver on benchmark cases; one JSON per case in ``bench/results/``.

    python bench/run.py [--quick] [--cases a,b] [--backend python|igl|auto]
                        [--set name=value ...] [--timeout SECONDS] [--out DIR] [--save-vertices]

Each case runs in a fresh subprocess (``--worker``) so that ``peak_memory_mb`` (``ru_maxrss`` of
that process) belongs to that case alone and a crash or timeout cannot take the others down.
Progress goes to stderr (a text bar, one update per Gauss-Newton iteration); the JSON files are
written atomically and ``bench/results/SUMMARY.md`` is regenerated at the end
(``bench/summarize.py``).

The solver is ``plastic_deform.solver`` (``$BENCH_SOLVER_MODULE`` substitutes another module
with the same ``solve``/``Settings`` API, e.g. a fake one in tests).

``--set name=value`` overrides a solver setting for every case (``--set max_iters=5``); values are
parsed as JSON when possible (numbers, true/false), else kept as strings.
"""

import argparse
import dataclasses
import datetime
import json
import math
import os
import platform
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

PROGRESS_TAG = "@@bench-progress "
DEFAULT_OUT = HERE / "results"


# -------------------------------------------------------------------------------------------
# Helpers shared by parent and worker
# -------------------------------------------------------------------------------------------

def _jsonable(x):
    """Convert numpy scalars/arrays, dataclasses, tuples and non-finite floats for json.dump."""
    import numpy as np

    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return _jsonable(dataclasses.asdict(x))
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, (str, int, bool)) or x is None:
        return x
    return repr(x)


def _write_json(path, data):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(_jsonable(data), f, indent=1, sort_keys=False)
        f.write("\n")
    os.replace(tmp, path)


def machine_info():
    import numpy
    import scipy

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info = {"cpu": cpu, "cpu_count": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "numpy": numpy.__version__,
            "scipy": scipy.__version__}
    try:
        info["affinity_cpus"] = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        pass
    try:
        info["loadavg_1min"] = os.getloadavg()[0]
    except (AttributeError, OSError):
        pass
    try:
        import igl  # noqa: F401

        info["igl"] = getattr(igl, "__version__", "present")
    except Exception:
        info["igl"] = None
    return info


def git_info():
    """Commit of the checkout (``$BENCH_GIT_COMMIT`` when running from an exported clean tree)."""
    if os.environ.get("BENCH_GIT_COMMIT"):
        return {"commit": os.environ["BENCH_GIT_COMMIT"], "solver_dirty": False, "exported": True}

    def run(*args):
        try:
            return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                                  timeout=10).stdout.strip()
        except Exception:
            return ""
    return {"commit": run("rev-parse", "--short", "HEAD"),
            "solver_dirty": bool(run("status", "--porcelain", "--", "solver"))}


def _parse_sets(items):
    out = {}
    for item in items or ():
        if "=" not in item:
            raise SystemExit(f"--set {item!r}: expected name=value")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out


# -------------------------------------------------------------------------------------------
# Worker: one case in this process
# -------------------------------------------------------------------------------------------

def _iteration_dict(it):
    if dataclasses.is_dataclass(it):
        return dataclasses.asdict(it)
    if isinstance(it, dict):
        return dict(it)
    keys = ("index", "objective", "landmark_rms", "landmark_max", "step", "seconds")
    return {k: getattr(it, k, None) for k in keys}


def _to_diag100(it, factor):
    """Add ``landmark_max_diag100`` / ``landmark_rms_diag100`` (the solver reports mesh units)."""
    for k in ("landmark_max", "landmark_rms"):
        v = it.get(k)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            it[k + "_diag100"] = v * factor
    return it


def _make_settings(Settings, values):
    """Settings(**values); names Settings does not know are reported, not silently dropped."""
    if dataclasses.is_dataclass(Settings):
        known = {f.name for f in dataclasses.fields(Settings)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise SystemExit(f"solver Settings has no field(s) {', '.join(unknown)}; "
                             f"known: {', '.join(sorted(known))}")
    return Settings(**values)


def run_case(name, backend="auto", overrides=None, progress_stream=None, save_vertices=None):
    """Solve one case and compute all metrics; returns the result dict (see module doc)."""
    import resource

    import numpy as np

    from bench import metrics as M
    from bench.cases import get_case

    case = get_case(name)
    overrides = dict(overrides or {})
    values = {**case.settings, **overrides}
    if backend is not None:
        values["backend"] = backend
    out = {
        "case": name, "description": case.description, "status": "error",
        "n_vertices": case.n_vertices, "n_triangles": case.n_triangles,
        "n_landmarks": int(len(case.landmarks)), "n_fixed": int(len(case.fixed)),
        "backend_requested": backend, "settings_requested": values,
        "paper_row": case.paper_row, "machine": machine_info(), "git": git_info(),
        "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    import importlib

    api = importlib.import_module(os.environ.get("BENCH_SOLVER_MODULE", "plastic_deform.solver"))
    Settings, solve = api.Settings, api.solve
    out["solver_module"] = api.__name__
    settings = _make_settings(Settings, values)
    out["settings"] = settings
    rest = case.vertices
    start_lm = M.landmark_error_diag100(rest, case.landmarks, case.targets, rest)
    out["initial_landmark_error_diag100"] = {"max": start_lm[0], "rms": start_lm[1]}
    to_d100 = 100.0 / M.bbox_diagonal(rest)
    baseline_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    t0 = time.perf_counter()

    def progress(iteration=None, *args, **kwargs):
        if progress_stream is None:
            return
        it = _to_diag100(_iteration_dict(iteration) if iteration is not None else {}, to_d100)
        it["elapsed"] = time.perf_counter() - t0
        progress_stream.write(PROGRESS_TAG + json.dumps(_jsonable(it)) + "\n")
        progress_stream.flush()

    result = solve(rest.copy(), case.triangles.copy(), case.landmarks.copy(), case.targets.copy(),
                   fixed=case.fixed.copy(), settings=settings, progress=progress)
    wall = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    x = np.asarray(result.vertices, dtype=np.float64)
    history = [_to_diag100(_iteration_dict(it), to_d100)
               for it in (getattr(result, "iterations", None) or [])]
    indices = [h.get("index") for h in history if isinstance(h.get("index"), (int, np.integer))]
    # a record with index 0 is the initial state, not a Gauss-Newton step
    n_iter = int(max(indices)) if indices and min(indices) == 0 else len(history)
    total = getattr(result, "total_seconds", None)
    total = float(total) if total is not None else wall
    lm_max, lm_rms = M.landmark_error_diag100(x, case.landmarks, case.targets, rest)
    diag = M.bbox_diagonal(rest)
    drift = (float(np.linalg.norm(x[case.fixed] - rest[case.fixed], axis=1).max() * 100 / diag)
             if len(case.fixed) else 0.0)
    spi = total / n_iter if n_iter else None
    out.update({
        "status": "ok",
        "backend": getattr(result, "backend", None),
        "iterations": n_iter,
        "iteration_history": history,
        "converged": bool(getattr(result, "converged", False)),
        "cancelled": bool(getattr(result, "cancelled", False)),
        "stop_reason": getattr(result, "stop_reason", None),
        "messages": list(getattr(result, "messages", None) or []),
        "landmark_error_diag100": {"max": lm_max, "rms": lm_rms},
        "solver_landmark_error_diag100": getattr(result, "landmark_error_diag100", None),
        "fixed_drift_diag100": drift,
        "total_seconds": total,
        "wall_seconds": wall,
        "seconds_per_iteration": spi,
        "peak_memory_mb": peak_mb,
        "baseline_memory_mb": baseline_mb,
        "timings": dict(getattr(result, "timings", None) or {}),
    })
    row = case.paper_row or {}
    if spi is not None and row.get("seconds_per_iteration"):
        out["ratio_seconds_per_iteration_to_paper"] = spi / row["seconds_per_iteration"]
    if not np.all(np.isfinite(x)):
        out["status"] = "error"
        out["error"] = "solver returned non-finite vertices"
        return out

    tm = time.perf_counter()
    T = case.triangles
    mt = {
        "curvature_change": M.curvature_change_stats(rest, x, T),
        "flipped_or_collapsed": M.flipped_or_collapsed(rest, x, T),
        "self_intersections": M.self_intersections(x, T),
        "self_intersections_rest": M.self_intersections(rest, T),
        "area_ratio": M.area_ratio_stats(rest, x, T),
    }
    if M.is_closed(T):
        mt["volume_rest"] = M.volume(rest, T)
        mt["volume"] = M.volume(x, T)
        mt["relative_volume_change"] = M.relative_volume_change(rest, x, T)
    if case.ground_truth is not None:
        out["rms_to_ground_truth_percent_diag"] = M.rms_to_ground_truth_percent_diag(
            x, case.ground_truth, rest)
        mt["ground_truth_curvature_change"] = M.curvature_change_stats(rest, case.ground_truth, T)
    out["metrics"] = mt
    out["metrics_seconds"] = time.perf_counter() - tm
    if save_vertices:
        Path(save_vertices).parent.mkdir(parents=True, exist_ok=True)
        np.save(save_vertices, x)
        out["vertices_file"] = os.fspath(save_vertices)
    return out


def worker_main(args):
    out_path = Path(args.out) / f"{args.worker}.json"
    overrides = _parse_sets(args.set)
    save = Path(args.out) / f"{args.worker}.vertices.npy" if args.save_vertices else None
    try:
        data = run_case(args.worker, args.backend, overrides, sys.stderr, save)
    except SystemExit:
        raise
    except BaseException as exc:  # record the failure, then exit non-zero
        data = {"case": args.worker, "status": "error", "backend_requested": args.backend,
                "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(),
                "git": git_info(), "machine": machine_info()}
        _write_json(out_path, data)
        print(data["traceback"], file=sys.stderr)
        return 1
    _write_json(out_path, data)
    return 0


# -------------------------------------------------------------------------------------------
# Parent: progress bar, subprocess per case
# -------------------------------------------------------------------------------------------

class Bar:
    """A one-line text progress bar on stderr (carriage return on a terminal, lines otherwise)."""

    def __init__(self, total, stream=sys.stderr, width=24):
        self.total, self.stream, self.width = total, stream, width
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self.done = 0

    def show(self, text):
        frac = self.done / self.total if self.total else 1.0
        n = int(round(frac * self.width))
        line = f"[{'#' * n}{'-' * (self.width - n)}] {self.done}/{self.total} {text}"
        if self.tty:
            self.stream.write("\r\033[K" + line[:160])
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def finish_line(self):
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _fmt(v, spec=".3g"):
    return "-" if v is None else format(v, spec)


def run_in_subprocess(name, args, bar):
    cmd = [sys.executable, os.fspath(Path(__file__).resolve()), "--worker", name,
           "--backend", args.backend, "--out", os.fspath(args.out)]
    for s in args.set or ():
        cmd += ["--set", s]
    if args.save_vertices:
        cmd.append("--save-vertices")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([os.fspath(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                            env=env, cwd=os.fspath(ROOT))
    tail = []

    def reader():
        for line in proc.stderr:
            if line.startswith(PROGRESS_TAG):
                try:
                    it = json.loads(line[len(PROGRESS_TAG):])
                except json.JSONDecodeError:
                    continue
                bar.show(f"{name}: it {it.get('index', '?')} lm max"
                         f" {_fmt(it.get('landmark_max_diag100'))} rms"
                         f" {_fmt(it.get('landmark_rms_diag100'))} (diag 100) step"
                         f" {_fmt(it.get('step'))}"
                         f" {it.get('elapsed', 0):.1f}s")
            else:
                tail.append(line.rstrip("\n"))
                del tail[:-40]

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    try:
        rc = proc.wait(timeout=args.timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        rc = None
    th.join(timeout=5)
    out_path = Path(args.out) / f"{name}.json"
    if rc is None:
        _write_json(out_path, {"case": name, "status": "timeout", "backend_requested": args.backend,
                               "error": f"killed after {args.timeout} s", "stderr_tail": tail,
                               "git": git_info(), "machine": machine_info()})
    elif rc != 0:
        try:
            data = json.loads(out_path.read_text())
            fresh = data.get("status") == "error"
        except Exception:
            fresh = False
        if not fresh:
            _write_json(out_path, {"case": name, "status": "error", "returncode": rc,
                                   "backend_requested": args.backend, "stderr_tail": tail,
                                   "git": git_info(), "machine": machine_info()})
    return rc, time.perf_counter() - t0, tail


def main(argv=None):
    from bench.cases import CASES, QUICK

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)}")
    p.add_argument("--cases", help=f"comma-separated subset of: {', '.join(CASES)}")
    p.add_argument("--backend", default="auto", choices=["auto", "python", "igl"])
    p.add_argument("--set", action="append", metavar="NAME=VALUE", help="override a solver setting")
    p.add_argument("--timeout", type=float, default=1800.0, help="seconds per case (default 1800)")
    p.add_argument("--out", default=os.fspath(DEFAULT_OUT), help="results folder")
    p.add_argument("--save-vertices", action="store_true", help="also write <case>.vertices.npy")
    p.add_argument("--no-summary", action="store_true", help="do not regenerate SUMMARY.md")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    args.out = Path(args.out).resolve()
    if args.worker:
        return worker_main(args)

    names = list(QUICK) if args.quick else list(CASES)
    if args.cases:
        names = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [n for n in names if n not in CASES]
    if unknown:
        p.error(f"unknown case(s) {', '.join(unknown)}; known: {', '.join(CASES)}")
    _parse_sets(args.set)  # validate early

    bar = Bar(len(names))
    failures = 0
    for name in names:
        bar.show(f"{name}: starting")
        rc, secs, tail = run_in_subprocess(name, args, bar)
        bar.done += 1
        try:
            data = json.loads((args.out / f"{name}.json").read_text())
        except Exception:
            data = {"status": "missing"}
        if data.get("status") == "ok":
            lm = data.get("landmark_error_diag100") or {}
            bar.show(f"{name}: ok, {data.get('iterations')} it, lm max {_fmt(lm.get('max'))},"
                     f" {_fmt(data.get('seconds_per_iteration'))} s/it, {secs:.1f}s wall")
        else:
            failures += 1
            bar.show(f"{name}: {data.get('status')} {data.get('error', '')}".strip())
            bar.finish_line()
            for line in tail[-15:]:
                print(f"    {line}", file=sys.stderr)
    bar.finish_line()
    if not args.no_summary:
        from bench.summarize import write_summary

        path = write_summary(args.out)
        print(f"wrote {path}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
