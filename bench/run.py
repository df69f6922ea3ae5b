"""Run the solver and its peers on benchmark cases; one JSON per case in ``bench/results/``.

    python bench/run.py [--quick] [--cases a,b] [--methods ours,arap,laplacian,shapeop,elastic]
                        [--backend python|igl|auto] [--set name=value ...] [--timeout SECONDS]
                        [--out DIR] [--save-vertices]

Our method's numbers are the top level of ``<case>.json``; each peer of ``bench/peers.py`` is
under ``peers[<method>]`` (all swept variants, the best one's numbers repeated at its top level),
measured with the same :func:`quality` function, and ``comparison`` holds the time ratios
ours/peer and the issue-6 targets (met or missed). ``--methods`` without ``ours`` keeps our
numbers from the existing file (``comparison.same_run`` then says they are from another run);
running ours keeps the peers already in the file.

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


def quality(case, x):
    """All quality numbers of deformed vertices ``x`` (n, 3) on ``case`` (the same for our
    method and every peer): ``landmark_error_diag100`` {max, rms}, ``fixed_drift_diag100``
    (largest anchor displacement), ``metrics`` (dH statistics and log histogram, broken
    triangles, self-intersections, area ratios, the case's named regions' area ratios, the
    enclosed volume (holes capped; none for a sheet), dH of the ground truth) and ``rms_to_ground_truth_percent_diag`` when
    the case has a ground truth."""
    import numpy as np

    from bench import metrics as M

    rest, T = case.vertices, case.triangles
    lm_max, lm_rms = M.landmark_error_diag100(x, case.landmark_spec, case.targets, rest)
    drift = (float(np.linalg.norm(x[case.fixed] - rest[case.fixed], axis=1).max() * 100
                   / M.bbox_diagonal(rest)) if len(case.fixed) else 0.0)
    dh = M.curvature_change(rest, x, T)
    mt = {
        "curvature_change": M.curvature_change_stats(rest, x, T),
        "curvature_change_histogram": M.log_histogram(dh),
        "flipped_or_collapsed": M.flipped_or_collapsed(rest, x, T),
        "self_intersections": M.self_intersections(x, T),
        "self_intersections_rest": M.self_intersections(rest, T),
        "area_ratio": M.area_ratio_stats(rest, x, T),
        "far_area_ratio": M.far_area_ratio(rest, x, T, case.landmark_spec, case.targets),
        "loose_part_drift_diag100": M.loose_part_drift(rest, x, T),
    }
    if case.regions:
        mt["region_area_ratio"] = {name: M.region_area_ratio(rest, x, T, v)
                                   for name, v in case.regions.items()}
    out = {"landmark_error_diag100": {"max": lm_max, "rms": lm_rms}, "fixed_drift_diag100": drift,
           "metrics": mt}
    if M.encloses_volume(rest, T):     # open meshes with their holes capped (metrics.py)
        mt["volume_rest"] = M.capped_volume(rest, T)
        mt["volume"] = M.capped_volume(x, T)
        mt["relative_volume_change"] = M.relative_volume_change(rest, x, T)
        mt["volume_capped"] = not M.is_closed(T)
    if case.ground_truth is not None:
        out["rms_to_ground_truth_percent_diag"] = M.rms_to_ground_truth_percent_diag(
            x, case.ground_truth, rest)
        mt["ground_truth_curvature_change"] = M.curvature_change_stats(rest, case.ground_truth, T)
    return out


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
        "run_id": os.environ.get("BENCH_RUN_ID"),
    }
    import importlib

    api = importlib.import_module(os.environ.get("BENCH_SOLVER_MODULE", "plastic_deform.solver"))
    Settings, solve = api.Settings, api.solve
    out["solver_module"] = api.__name__
    settings = _make_settings(Settings, values)
    out["settings"] = settings
    rest = case.vertices
    start_lm = M.landmark_error_diag100(rest, case.landmark_spec, case.targets, rest)
    out["initial_landmark_error_diag100"] = {"max": start_lm[0], "rms": start_lm[1]}
    to_d100 = 100.0 / M.bbox_diagonal(rest)
    baseline_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    t0 = time.perf_counter()

    # The volume along the path: where an edit inflates (a stage of the continuation) shows in
    # the iteration history, not only in the final shape.
    caps = M.boundary_caps(case.triangles) if M.encloses_volume(rest, case.triangles) else None
    rest_volume = M.capped_volume(rest, case.triangles, caps) if caps is not None else None
    volume_at = {}

    def progress(iteration=None, vertices=None, *args, **kwargs):
        it = _iteration_dict(iteration) if iteration is not None else {}
        index = it.get("index")
        if caps is not None and vertices is not None and isinstance(index, (int, np.integer)):
            volume = M.capped_volume(vertices, case.triangles, caps)
            volume_at[int(index)] = volume / rest_volume - 1.0
        if progress_stream is None:
            return
        it = _to_diag100(it, to_d100)
        it["elapsed"] = time.perf_counter() - t0
        progress_stream.write(PROGRESS_TAG + json.dumps(_jsonable(it)) + "\n")
        progress_stream.flush()

    landmarks = case.points if case.points is not None else case.landmarks.copy()
    result = solve(rest.copy(), case.triangles.copy(), landmarks, case.targets.copy(),
                   fixed=case.fixed.copy(), settings=settings, progress=progress)
    wall = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    x = np.asarray(result.vertices, dtype=np.float64)
    history = [_to_diag100(_iteration_dict(it), to_d100)
               for it in (getattr(result, "iterations", None) or [])]
    for h in history:
        if h.get("index") in volume_at:
            h["relative_volume_change"] = volume_at[h["index"]]
    indices = [h.get("index") for h in history if isinstance(h.get("index"), (int, np.integer))]
    # a record with index 0 is the initial state, not a Gauss-Newton step
    n_iter = int(max(indices)) if indices and min(indices) == 0 else len(history)
    total = getattr(result, "total_seconds", None)
    total = float(total) if total is not None else wall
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
        "solver_landmark_error_diag100": getattr(result, "landmark_error_diag100", None),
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
    out.update(quality(case, x))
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
# Peers (bench/peers.py): one method of one case in this process
# -------------------------------------------------------------------------------------------

#: a peer variant "reaches the landmarks" when its max landmark error (diag 100) is at most this.
LM_OK = 1.0

#: cases with large strains, where ours must beat every peer's dH p99 (issue 6). The
#: Botsch-Sorkine cylinder, cactus and bar are large-rotation, small-strain edits (paper Fig. 12).
LARGE_STRAIN = ("squarespike", "sphere", "tube", "bunny_grow", "bunny_grow2", "bunny_ears")

#: the peers whose total time ours is compared against (issue 6).
TIME_PEERS = ("arap", "laplacian")
#: triangle counts at which the issue's memory target (<= 2 GB at 25k) is checked.
MEMORY_SIZE = (20000, 30000)


def pick_best(variants):
    """Index of the variant a user would keep: the lowest dH p99 among the ok variants whose
    landmark max error is at most ``LM_OK``; if none reaches the landmarks, the lowest landmark
    max error; None if no variant is ok."""
    ok = [i for i, v in enumerate(variants) if v.get("status") == "ok"]
    if not ok:
        return None
    lm = {i: variants[i]["landmark_error_diag100"]["max"] for i in ok}
    near = [i for i in ok if lm[i] <= LM_OK]
    if near:
        return min(near, key=lambda i: variants[i]["metrics"]["curvature_change"]["p99"])
    return min(ok, key=lambda i: lm[i])


def run_peer_method(name, method, save_vertices=None):
    """Every config of ``bench.peers.VARIANTS[method]`` on case ``name``, each measured with
    :func:`quality`; the best variant's (:func:`pick_best`) numbers are repeated at the top
    level. ``peak_memory_mb`` is this process's peak RSS (the method's imports included)."""
    import resource

    import numpy as np

    from bench import peers
    from bench.cases import get_case

    case = get_case(name)
    if case.points is not None:
        return {"method": method, "status": "unavailable",
                "error": "surface landmarks: the peers take vertex handles"}
    out = {"method": method, "status": "error", "run_id": os.environ.get("BENCH_RUN_ID"),
           "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "baseline_memory_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    variants, best_x = [], {}
    for i, cfg in enumerate(peers.VARIANTS[method]):
        v = {"config": cfg, "status": "error"}
        try:
            r = peers.run_peer(method, case, cfg)
        except Exception as exc:
            v["error"] = f"{type(exc).__name__}: {exc}"
            variants.append(v)
            continue
        v.update({"total_seconds": r.seconds, "iterations": r.iterations, "converged": r.converged,
                  "seconds_per_iteration": r.seconds / r.iterations if r.iterations else None})
        if r.notes:
            v["notes"] = r.notes
        if np.all(np.isfinite(r.vertices)):
            v["status"] = "ok"
            v.update(quality(case, r.vertices))
            best_x[i] = r.vertices
        else:
            v["error"] = "non-finite vertices"
        variants.append(v)
    out["peak_memory_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    best = pick_best(variants)
    out.update({"variants": variants, "best": best,
                "selection": f"lowest dH p99 among variants with landmark max <= {LM_OK} "
                             "(diag 100), else lowest landmark max"})
    if best is None:
        out["error"] = "; ".join(v.get("error", "") for v in variants)
        return out
    out["status"] = "ok"
    for k, val in variants[best].items():
        out.setdefault(k, val)
    if save_vertices:
        np.save(save_vertices, best_x[best])
        out["vertices_file"] = os.fspath(save_vertices)
    return out


def peer_worker_main(args):
    """``--worker CASE --method M``: write ``<out>/<CASE>.<M>.part.json`` for the parent."""
    out_path = Path(args.out) / f"{args.worker}.{args.method}.part.json"
    save = (Path(args.out) / f"{args.worker}.{args.method}.vertices.npy"
            if args.save_vertices else None)
    try:
        data = run_peer_method(args.worker, args.method, save)
    except BaseException as exc:
        data = {"method": args.method, "status": "error", "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc()}
        _write_json(out_path, data)
        print(data["traceback"], file=sys.stderr)
        return 1
    _write_json(out_path, data)
    return 0


def _child_env():
    """Environment of a case's subprocess: this repository importable, and the allocator
    settings the add-on's solver process runs with."""
    from plastic_deform.solver.worker import ALLOCATOR_ENV

    env = dict(ALLOCATOR_ENV, **os.environ)
    env["PYTHONPATH"] = os.pathsep.join([os.fspath(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def run_peer_subprocess(name, method, args):
    """Run one peer method on one case in a fresh process; returns its result dict."""
    part = Path(args.out) / f"{name}.{method}.part.json"
    part.unlink(missing_ok=True)
    cmd = [sys.executable, os.fspath(Path(__file__).resolve()), "--worker", name,
           "--method", method, "--out", os.fspath(args.out)]
    if args.save_vertices:
        cmd.append("--save-vertices")
    env = _child_env()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=os.fspath(ROOT),
                              timeout=args.timeout)
    except subprocess.TimeoutExpired:
        return {"method": method, "status": "timeout", "error": f"killed after {args.timeout} s"}
    try:
        data = json.loads(part.read_text())
        part.unlink()
    except (OSError, json.JSONDecodeError):
        data = {"method": method, "status": "error", "returncode": proc.returncode,
                "stderr_tail": proc.stderr.splitlines()[-15:]}
    return data


def compare(data):
    """Ours against the peers stored in one case's result: ``time_ratio_ours_to_peer``
    (our total seconds / the peer's best variant's), whether both come from the same run, and
    the issue-6 targets with ``met`` true/false (None when a number is missing)."""
    ours = data if data.get("status") == "ok" else None
    peers = {m: p for m, p in (data.get("peers") or {}).items() if p.get("status") == "ok"}
    out = {"time_ratio_ours_to_peer": {}, "same_run": {}, "targets": {}}
    for m, p in peers.items():
        if ours and p.get("total_seconds"):
            out["time_ratio_ours_to_peer"][m] = ours["total_seconds"] / p["total_seconds"]
        out["same_run"][m] = bool(ours and ours.get("run_id") and ours.get("run_id") == p.get("run_id"))
    ours_p99 = ours["metrics"]["curvature_change"]["p99"] if ours else None
    peer_p99 = {m: p["metrics"]["curvature_change"]["p99"] for m, p in peers.items()}
    # a peer that stops short of the landmarks did not make the same edit (no motion, no dH)
    reached = {m: v for m, v in peer_p99.items()
               if peers[m]["landmark_error_diag100"]["max"] <= LM_OK}
    below = lambda ref: (None if ours_p99 is None or not ref  # noqa: E731
                         else all(ours_p99 < v for v in ref.values()))
    out["targets"]["dH_p99_below_every_peer"] = {
        "applies": data.get("case") in LARGE_STRAIN, "ours": ours_p99, "peers": peer_p99,
        "peers_reaching_landmarks": sorted(reached), "met": below(reached),
        "met_against_all_peers": below(peer_p99),
        "rule": f"met: ours < the dH p99 of every peer whose landmark max error <= {LM_OK} "
                "(diag 100); met_against_all_peers: also against peers that stop short"}
    if ours and ours.get("rms_to_ground_truth_percent_diag") is not None:
        gt = {m: p["rms_to_ground_truth_percent_diag"] for m, p in peers.items()
              if p.get("rms_to_ground_truth_percent_diag") is not None}
        ours_gt = ours["rms_to_ground_truth_percent_diag"]
        out["targets"]["rms_to_ground_truth_below_every_peer"] = {
            "applies": True, "ours": ours_gt, "peers": gt,
            "met": all(ours_gt < v for v in gt.values()) if gt else None}
        exact = ours["metrics"]["ground_truth_curvature_change"]["p99"]
        out["targets"]["dH_p99_below_every_peer"]["note"] = (
            f"the exact answer's own dH p99 is {exact:.3g}: with a ground truth, dH measures "
            "change, not error; RMS to the ground truth is the quality measure")
    spi = ours.get("ratio_seconds_per_iteration_to_paper") if ours else None
    out["targets"]["seconds_per_iteration_fifth_of_paper"] = {
        "applies": spi is not None, "ours_over_paper": spi,
        "met": None if spi is None else spi <= 0.2,
        "rule": "our seconds per Gauss-Newton iteration <= 1/5 of the paper's Table 1 row"}
    n, mb = data.get("n_triangles"), ours.get("peak_memory_mb") if ours else None
    out["targets"]["peak_memory_2GB_at_25k_triangles"] = {
        "applies": n is not None and MEMORY_SIZE[0] <= n <= MEMORY_SIZE[1], "ours_mb": mb,
        "met": None if mb is None else mb <= 2048,
        "rule": f"peak memory <= 2048 MB on a case of {MEMORY_SIZE[0]}-{MEMORY_SIZE[1]} triangles"}
    out["targets"]["total_time_vs"] = {m: out["time_ratio_ours_to_peer"].get(m) for m in TIME_PEERS}
    out["missed"] = [k for k, t in out["targets"].items()
                     if isinstance(t, dict) and t.get("applies") and t.get("met") is False]
    return out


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
    env = _child_env()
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


PEER_METHODS = ("arap", "laplacian", "shapeop", "elastic")


def _read_json(path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _methods(spec, parser):
    """``(methods, skipped)``: the methods to run (``ours`` and peer names) and ``{peer:
    reason}`` for peers that cannot run here. Default: ours + every available peer; ``none``:
    nothing (only recompute ``comparison`` from the files)."""
    from bench.peers import available

    why = available()
    if spec is None:
        names = ["ours", *PEER_METHODS]
    elif spec.strip() == "none":
        names = []
    else:
        names = [m.strip() for m in spec.split(",") if m.strip()]
    bad = [m for m in names if m != "ours" and m not in PEER_METHODS]
    if bad:
        parser.error(f"unknown method(s) {', '.join(bad)}; known: ours, {', '.join(PEER_METHODS)}")
    skipped = {m: why[m] for m in names if m != "ours" and why.get(m)}
    return [m for m in names if m not in skipped], skipped


def refresh_quality(name, data, out_dir):
    """Recompute :func:`quality` of ours and of every peer from their saved vertices
    (``<case>.vertices.npy``, ``<case>.<method>.vertices.npy``), so a new metric reaches results
    that are not rerun. Returns the methods refreshed."""
    import numpy as np

    from bench.cases import get_case

    case = get_case(name)
    stored = [("ours", data)] + [(m, p) for m, p in (data.get("peers") or {}).items()
                                 if p.get("status") == "ok"]
    done = []
    for method, result in stored:
        path = Path(out_dir) / (f"{name}.vertices.npy" if method == "ours"
                                else f"{name}.{method}.vertices.npy")
        if result.get("status") == "ok" and path.is_file():
            result.update(quality(case, np.load(path)))
            done.append(method)
    return done


def _run_peers(name, data, methods, skipped, args, bar):
    """Run the peer ``methods`` on case ``name``, store them in ``data["peers"]`` (unavailable
    ones with their reason), add :func:`compare` and write the case file. Returns the number of
    peers that failed."""
    peers = data.setdefault("peers", {})
    failed = 0
    for m in methods:
        if m == "ours":
            continue
        bar.show(f"{name}: {m}")
        peers[m] = run_peer_subprocess(name, m, args)
        if peers[m].get("status") == "unavailable":
            bar.show(f"{name}: {m} unavailable: {peers[m].get('error', '')}")
        elif peers[m].get("status") != "ok":
            failed += 1
            bar.show(f"{name}: {m} {peers[m].get('status')} {peers[m].get('error', '')}".strip())
        else:
            lm = peers[m]["landmark_error_diag100"]["max"]
            bar.show(f"{name}: {m} ok, lm max {_fmt(lm)}, dH p99"
                     f" {_fmt(peers[m]['metrics']['curvature_change']['p99'])},"
                     f" {_fmt(peers[m]['total_seconds'])} s")
    for m, why in skipped.items():
        peers[m] = {"method": m, "status": "unavailable", "error": why}
    data["comparison"] = compare(data)
    _write_json(Path(args.out) / f"{name}.json", data)
    return failed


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
    p.add_argument("--methods", help="comma-separated: ours and/or peers "
                   f"({', '.join(PEER_METHODS)}); default ours + the peers available here; "
                   "'none' only recomputes the comparisons")
    p.add_argument("--requality", action="store_true",
                   help="with --methods none: recompute every stored result's quality metrics "
                        "from its saved vertices")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    p.add_argument("--method", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    args.out = Path(args.out).resolve()
    if args.worker:
        return peer_worker_main(args) if args.method else worker_main(args)

    names = list(QUICK) if args.quick else list(CASES)
    if args.cases:
        names = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [n for n in names if n not in CASES]
    if unknown:
        p.error(f"unknown case(s) {', '.join(unknown)}; known: {', '.join(CASES)}")
    _parse_sets(args.set)  # validate early
    methods, skipped = _methods(args.methods, p)
    os.environ.setdefault("BENCH_RUN_ID", datetime.datetime.now(datetime.timezone.utc)
                          .strftime("%Y%m%dT%H%M%S") + f"-{os.getpid()}")

    bar = Bar(len(names))
    failures = 0
    for name in names:
        path = args.out / f"{name}.json"
        old = _read_json(path)
        if "ours" not in methods:
            if old is None and not methods:
                continue                      # --methods none: nothing to recompute
            data = old or {"case": name, "status": "missing", "error": "ours not run yet"}
            if args.requality and old is not None:
                bar.show(f"{name}: quality of {', '.join(refresh_quality(name, data, args.out))}")
            failures += _run_peers(name, data, methods, skipped, args, bar)
            bar.done += 1
            continue
        bar.show(f"{name}: starting")
        rc, secs, tail = run_in_subprocess(name, args, bar)
        data = _read_json(path) or {"case": name, "status": "missing"}
        data["peers"] = dict((old or {}).get("peers") or {})
        failures += _run_peers(name, data, methods, skipped, args, bar)
        bar.done += 1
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
