"""The solver paths side by side: python (numpy + SuperLU), igl (libigl everywhere) and auto.

    python bench/backends.py [--cases sphere,squarespike,...] [--backends python,igl,auto]
                             [--max-iters N] [--out DIR] [--timeout S]

Every (case, backend) runs in its own subprocess (``--worker``), so ``peak_memory_mb``
(``ru_maxrss``) belongs to that run alone. Per run: seconds per Gauss-Newton iteration, total,
``result.timings`` (assembly, factorization, ...), the time spent *inside* the backend's
``factor`` and ``Factor.solve`` (measured by a thin wrapper around the backend), libigl call
statistics (longest single call = longest GIL hold), the longest stall of a Python thread that
ticks every millisecond during the solve (what a Blender UI timer would feel), and the max
vertex difference against the python path in units of the bounding-box diagonal. The cases of
``CHILD_CASES`` are also solved on igl in a :class:`~plastic_deform.solver.worker.Child` process
(``igl@child``), as the add-on solves, to measure the stall the UI process sees then.

``tube17k`` is this script's own GIL case: the arch case's open tube at 136 rings x 64
segments = 17280 triangles (both end rings fixed, the middle ring lifted 0.3).

Results: ``bench/results/backends.json`` and ``bench/results/backends.md``.
"""

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

DEFAULT_CASES = ("sphere", "squarespike", "bunny_grow", "cylinder", "tube17k")
DEFAULT_ITERS = {"sphere": 5, "squarespike": 4, "bunny_grow": 2, "cylinder": 1, "tube17k": 1}
GIL_LIMIT = 0.1  # seconds a libigl call may hold the GIL inside the iteration loop
CHILD_CASES = ("tube17k",)  # also solved on igl in a child process, as the add-on does


def tube17k():
    import numpy as np

    from bench.cases import Case, open_tube

    rings, segments = 136, 64
    V, F = open_tube(rings, segments, length=4.0, radius=0.5)
    ring = lambda r: np.arange(r * segments, (r + 1) * segments, dtype=np.int64)  # noqa: E731
    fixed = np.concatenate([ring(0), ring(rings - 1)])
    landmarks = ring(rings // 2)
    return Case(name="tube17k", vertices=V, triangles=F, landmarks=landmarks,
                targets=V[landmarks] + np.array([0.0, 0.0, 0.3]), fixed=fixed,
                settings={"mode": "grow"}, ground_truth=None, paper_row={},
                description=f"open tube {rings} rings x {segments} ({len(V)} V / {len(F)} F), "
                            "end rings fixed, middle ring lifted 0.3 (GIL measurement case)")


def load_case(name):
    if name == "tube17k":
        return tube17k()
    from bench.cases import get_case

    return get_case(name)


# -------------------------------------------------------------------------------------------
# worker


class _TimedFactor:
    def __init__(self, inner, rec):
        self._inner, self._rec = inner, rec

    def solve(self, b):
        t0 = time.perf_counter()
        try:
            return self._inner.solve(b)
        finally:
            self._rec.add("solve", time.perf_counter() - t0)


class _Rec(dict):
    def add(self, key, dt):
        self[key + "_seconds"] = self.get(key + "_seconds", 0.0) + dt
        self[key + "_count"] = self.get(key + "_count", 0) + 1
        self[key + "_max_seconds"] = max(self.get(key + "_max_seconds", 0.0), dt)


class TimedBackend:
    """Wraps a backend: times every factor() and Factor.solve() call; everything else passes."""

    def __init__(self, inner):
        self._inner, self.name, self.rec = inner, inner.name, _Rec()

    def factor(self, K):
        t0 = time.perf_counter()
        try:
            return _TimedFactor(self._inner.factor(K), self.rec)
        finally:
            self.rec.add("factor", time.perf_counter() - t0)
            self.rec["max_dofs"] = max(self.rec.get("max_dofs", 0), K.shape[0])

    def topology(self, triangles, n_vertices):
        t0 = time.perf_counter()
        try:
            return self._inner.topology(triangles, n_vertices)
        finally:
            self.rec.add("topology", time.perf_counter() - t0)

    def __getattr__(self, name):
        return getattr(self._inner, name)


class Ticker:
    """A Python thread that wakes every millisecond; its longest gap is the longest GIL stall."""

    def __init__(self, period=0.001):
        self.period, self.max_gap, self._stop = period, 0.0, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        last = time.perf_counter()
        while not self._stop.is_set():
            time.sleep(self.period)
            now = time.perf_counter()
            self.max_gap = max(self.max_gap, now - last - self.period)
            last = now

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def worker(case_name, backend_name, max_iters, vertices_out):
    import resource

    import numpy as np

    from plastic_deform.solver import Settings, api
    from plastic_deform.solver.backend import get_backend

    backend_name, _, host = backend_name.partition("@")
    case = load_case(case_name)
    timed = TimedBackend(get_backend(backend_name))
    api.get_backend = lambda name: timed  # the run's backend, wrapped (this process only)
    settings = Settings(**{**case.settings, "max_iters": max_iters, "backend": backend_name})
    request = dict(vertices=case.vertices.copy(), triangles=case.triangles.copy(),
                   landmarks=case.landmarks.copy(), targets=case.targets.copy(),
                   fixed=case.fixed.copy(), settings=settings)
    with Ticker() as ticker:
        t0 = time.perf_counter()
        result = solve_in_child(request) if host == "child" else api.solve(**request)
        wall = time.perf_counter() - t0
    np.save(vertices_out, np.asarray(result.vertices, dtype=np.float64))
    n_iter = max([it.index for it in result.iterations] or [0])
    inner = timed._inner
    out = {
        "case": case_name, "backend_requested": backend_name + (f"@{host}" if host else ""),
        "backend": result.backend + (" in a child process" if host else ""), "host": host or None,
        "n_vertices": int(len(case.vertices)), "n_triangles": int(len(case.triangles)),
        "max_iters": max_iters, "iterations": int(n_iter), "converged": bool(result.converged),
        "total_seconds": float(result.total_seconds), "wall_seconds": wall,
        "seconds_per_iteration": float(result.total_seconds) / n_iter if n_iter else None,
        "peak_memory_mb": max(resource.getrusage(who).ru_maxrss for who in
                              (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)) / 1024.0,
        "timings": dict(result.timings), "backend_calls": dict(timed.rec),
        "ui_stall_max_seconds": ticker.max_gap,
        "solver_path": os.path.dirname(api.__file__),
    }
    stats = getattr(inner, "stats", None)
    if stats is not None and not host:
        name, longest = stats.longest_call()
        out["igl"] = {"version": inner.version, "factorization": inner.factorization,
                      "calls": stats["calls"], "llt": stats["llt"], "lu": stats["lu"],
                      "superlu_fallback": stats["superlu_fallback"],
                      "longest_call": name, "longest_call_seconds": longest}
    return out


def solve_in_child(request):
    """The solve as the add-on runs it: in a :class:`~plastic_deform.solver.worker.Child`, so
    this process's ticker measures what Blender's UI would feel (igl calls hold the child's GIL)."""
    from plastic_deform.solver.worker import Child

    child = Child()
    try:
        for kind, payload, *_ in child.solve(request):
            if kind == "done":
                return payload
            if kind == "error":
                raise payload
        raise RuntimeError("solver process ended unexpectedly")
    finally:
        child.close()


# -------------------------------------------------------------------------------------------
# parent


def snapshot(tmp):
    """Copy the package (root ``__init__.py``, ``solver/``, ``bench/``) as it is now into
    ``tmp/pkg/plastic_deform``: every run of one report uses the same solver code even while
    others edit the working tree. Returns the directory to put first on ``PYTHONPATH``."""
    import shutil

    dst = Path(tmp) / "pkg" / "plastic_deform"
    dst.mkdir(parents=True)
    shutil.copy2(ROOT / "__init__.py", dst / "__init__.py")
    ignore = shutil.ignore_patterns("__pycache__", "results", "*.pyc")
    for d in ("solver", "bench"):
        shutil.copytree(ROOT / d, dst / d, ignore=ignore)
    return dst


def run_one(case, backend, iters, tmp, timeout, snap):
    vout = tmp / f"{case}-{backend}.npy"
    cmd = [sys.executable, os.fspath(snap / "bench" / "backends.py"), "--worker", case, backend,
           str(iters), os.fspath(vout)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([os.fspath(snap.parent), os.fspath(snap)])}
    env.pop("PLASTIC_DEFORM_BACKEND", None)
    from bench.cases import mesh_dir

    env["PLASTIC_DEFORM_MESHES"] = os.fspath(mesh_dir())  # the snapshot copies code, not data/
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=snap,
                              env=env)
    except subprocess.TimeoutExpired:
        return {"case": case, "backend_requested": backend, "status": "timeout",
                "seconds": time.perf_counter() - t0}, None
    if proc.returncode != 0:
        return {"case": case, "backend_requested": backend, "status": "error",
                "stderr_tail": proc.stderr[-2000:]}, None
    data = json.loads(proc.stdout.strip().splitlines()[-1])
    data["status"] = "ok"
    return data, vout


def _git():
    def g(*a):
        try:
            return subprocess.run(["git", *a], capture_output=True, text=True, cwd=ROOT).stdout.strip()
        except OSError:
            return None
    return {"commit": g("rev-parse", "HEAD"),
            "dirty_solver_files": [l[3:] for l in (g("status", "--porcelain", "solver") or "").splitlines()]}


def _f(x, fmt="{:.3g}"):
    return "-" if x is None else fmt.format(x)


def write_markdown(report, path):
    rows = report["runs"]
    lines = [
        "# Solver paths side by side (`bench/backends.py`)", "",
        f"libigl {report.get('libigl_version')}, numpy {report['numpy']}, scipy {report['scipy']}; "
        f"{report['machine']}. `python` = numpy topology + SuperLU; `igl` = libigl everywhere "
        "(Eigen SimplicialLLT / SparseLU through `min_quad_with_fixed`); `auto` = libigl topology "
        "with CHOLMOD factorizations (`igl+cholmod`, SuperLU without cvxopt). Iterations capped per case (`it`). "
        "factor / solve = seconds inside `backend.factor` / `Factor.solve`; "
        "longest igl = longest single libigl call (holds the GIL); UI stall = longest gap of a "
        "1 ms Python ticker thread during the solve; dx = max vertex difference to the python "
        "path / bounding-box diagonal.", "",
        "| case | V / F | backend | it | s/it | total s | factor s (n, max) | solve s (n) "
        "| assembly s | topology s | peak MB | longest igl call | UI stall s | SuperLU fallback "
        "| dx / diag |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r.get("status") != "ok":
            lines.append(f"| {r['case']} | - | {r['backend_requested']} | **{r.get('status')}** "
                         "| | | | | | | | | | | |")
            continue
        c = r["backend_calls"]
        igl = r.get("igl") or {}
        longest = (f"{igl['longest_call']} {igl['longest_call_seconds']:.3f}"
                   if igl.get("longest_call") else "-")
        lines.append(
            f"| {r['case']} | {r['n_vertices']} / {r['n_triangles']} | {r['backend']} "
            f"| {r['iterations']} | {_f(r['seconds_per_iteration'])} | {_f(r['total_seconds'])} "
            f"| {_f(c.get('factor_seconds'))} ({c.get('factor_count', 0)}, "
            f"{_f(c.get('factor_max_seconds'))}) | {_f(c.get('solve_seconds'))} "
            f"({c.get('solve_count', 0)}) | {_f(r['timings'].get('assembly'))} "
            f"| {_f(c.get('topology_seconds'))} | {_f(r['peak_memory_mb'], '{:.0f}')} | {longest} "
            f"| {_f(r['ui_stall_max_seconds'])} | {igl.get('superlu_fallback', '-')} "
            f"| {_f(r.get('max_vertex_difference_over_diag'), '{:.1e}')} |")
    geo = report.get("geometry_ms")
    if geo:
        lines += ["", f"## Geometry and metric helpers ({geo['case']}, {geo['n_triangles']} triangles, "
                  "ms per call)", "", "| helper | numpy | libigl |", "|---|---|---|"]
        lines += [f"| {k} | {v['numpy_ms']:.1f} | {v['igl_ms']:.1f} |"
                  for k, v in geo.items() if isinstance(v, dict)]
    g = report.get("gil")
    if g:
        lines += ["", "## GIL", "", g["summary"]]
    full = report.get("full_solves")
    if full:
        lines += ["", "## Full solves (no iteration cap)", "",
                  "| case | backend | it | converged | lm err (diag 100) | seconds | dx / diag |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {r['case']} | {r['backend']} | {r['it']} | {r['converged']} | {r['lm']:.4f} "
                  f"| {r['secs']:.0f} | {_f(r.get('dx_over_diag'), '{:.1e}')} |" for r in full]
        if report.get("full_solves_note"):
            lines += ["", report["full_solves_note"]]
    for m in report.get("merged", []):
        lines += ["", f"Also merged: {', '.join(m['cases'])} (run {m['started']}, solver snapshot "
                  f"{(m['git'].get('solver_snapshot_sha256') or '')[:12]}; the header's run: "
                  f"{(report['git'].get('solver_snapshot_sha256') or '')[:12]})."]
    lines += ["", "## Decision for `auto`", "", report["auto_decision"], ""]
    Path(path).write_text("\n".join(lines))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--worker", nargs=4, metavar=("CASE", "BACKEND", "ITERS", "NPY"), help=argparse.SUPPRESS)
    p.add_argument("--cases", default=",".join(DEFAULT_CASES))
    p.add_argument("--backends", default="python,igl,auto")
    p.add_argument("--max-iters", type=int, default=None, help="cap for every case (default per case)")
    p.add_argument("--out", type=Path, default=HERE / "results")
    p.add_argument("--timeout", type=float, default=900)
    p.add_argument("--markdown-from", type=Path, nargs="+", metavar="JSON",
                   help="only rewrite backends.json/.md from these reports (runs concatenated; "
                        "the first report's header is kept, the others' git info is listed)")
    args = p.parse_args(argv)
    if args.markdown_from:
        reports = [json.loads(f.read_text()) for f in args.markdown_from]
        report = reports[0]
        for other in reports[1:]:
            report["runs"] += other["runs"]
            report.setdefault("merged", []).append({"git": other["git"], "started": other["started"],
                                                    "cases": sorted({r["case"] for r in other["runs"]})})
        report["gil"] = gil_summary(report["runs"])
        report["auto_decision"] = decide(report["runs"])
        report.setdefault("geometry_ms", geometry_micro())
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "backends.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
        write_markdown(report, args.out / "backends.md")
        return 0
    if args.worker:
        case, backend, iters, npy = args.worker
        print(json.dumps(worker(case, backend, int(iters), npy)))
        return 0

    import platform
    import tempfile

    import numpy as np
    import scipy

    from bench.metrics import bbox_diagonal
    from plastic_deform.solver.backend import igl_import_error

    backends = args.backends.split(",")
    if "python" in backends:
        backends = ["python"] + [b for b in backends if b != "python"]
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        snap = snapshot(tmp)
        git = _git()
        import hashlib

        h = hashlib.sha256()
        for f in sorted((snap / "solver").glob("*.py")):
            h.update(f.name.encode() + b"\0" + f.read_bytes())
        git["solver_snapshot_sha256"] = h.hexdigest()
        for case in args.cases.split(","):
            iters = args.max_iters or DEFAULT_ITERS.get(case, 3)
            diag = bbox_diagonal(load_case(case).vertices)
            ref = None
            for backend in backends + ["igl@child"] * (case in CHILD_CASES and "igl" in backends):
                print(f"{case} / {backend} (max_iters {iters}) ...", file=sys.stderr, flush=True)
                data, vout = run_one(case, backend, iters, tmp, args.timeout, snap)
                if vout is not None:
                    x = np.load(vout)
                    if backend == "python":
                        ref = x
                    if ref is not None:
                        data["max_vertex_difference_over_diag"] = float(np.abs(x - ref).max() / diag)
                print(f"  {data.get('status')} total {data.get('total_seconds')} "
                      f"dx {data.get('max_vertex_difference_over_diag')}", file=sys.stderr, flush=True)
                runs.append(data)

    reason = igl_import_error()
    report = {
        "generated_by": "bench/backends.py", "git": git,
        "note": "all runs use one snapshot of solver/ and bench/ taken at the start",
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}",
        "numpy": np.__version__, "scipy": scipy.__version__,
        "libigl_version": None if reason else __import__("plastic_deform.solver.igl_backend",
                                                         fromlist=["x"]).LIBIGL_VERSION,
        "libigl_missing_reason": reason, "gil_limit_seconds": GIL_LIMIT, "runs": runs,
    }
    report["gil"] = gil_summary(runs)
    report["auto_decision"] = decide(runs)
    report["geometry_ms"] = geometry_micro()
    previous = args.out / "backends.json"
    if previous.exists():  # the full solves are measured by hand (hours); keep them, dated
        report.update({k: v for k, v in json.loads(previous.read_text()).items()
                       if k in ("full_solves", "full_solves_note")})
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "backends.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    write_markdown(report, args.out / "backends.md")
    print(f"wrote {args.out / 'backends.json'} and {args.out / 'backends.md'}", file=sys.stderr)
    return 0


def geometry_micro(case="tube17k", repeat=5):
    """Milliseconds per call, numpy (solver/bench code) vs libigl, for the geometry and metric
    helpers of the backends on one case (outside any solve)."""
    from bench import metrics
    from plastic_deform.solver.backend import PythonBackend, igl_import_error

    if igl_import_error():
        return None
    from plastic_deform.solver.igl_backend import IglBackend

    c = load_case(case)
    V, F = c.vertices, c.triangles
    be, py = IglBackend(), PythonBackend()

    def ms(f, n=repeat):
        f()
        t = time.perf_counter()
        for _ in range(n):
            f()
        return (time.perf_counter() - t) / n * 1e3

    pairs = {
        "topology": (lambda: py.topology(F, len(V)), lambda: be.topology(F, len(V))),
        "face_normals": (lambda: py.face_normals(V, F), lambda: be.face_normals(V, F)),
        "cotangent_laplacian_vectors": (lambda: metrics.cotangent_laplacian_vectors(V, F),
                                        lambda: be.cotangent_laplacian_vectors(V, F)),
        "vertex_areas_voronoi": (lambda: metrics.vertex_areas(V, F), lambda: be.vertex_areas(V, F)),
        "self_intersections": (lambda: metrics.self_intersections(V, F),
                               lambda: be.self_intersections(V, F)),
    }
    out = {"case": case, "n_triangles": int(len(F))}
    for name, (a, b) in pairs.items():
        n = 2 if name == "self_intersections" else repeat
        out[name] = {"numpy_ms": ms(a, n), "igl_ms": ms(b, n)}
    out["igl_longest_call"] = be.stats.longest_call()
    return out


def gil_summary(runs):
    """Longest libigl call and UI stall per backend on the largest case (or None)."""
    gil_runs = [r for r in runs if r.get("status") == "ok" and r.get("igl")]
    if gil_runs:
        big = max(gil_runs, key=lambda r: r["n_triangles"])
        per = {r["backend"]: {"longest_call": r["igl"]["longest_call"],
                              "longest_call_seconds": r["igl"]["longest_call_seconds"],
                              "ui_stall_max_seconds": r["ui_stall_max_seconds"]}
               for r in gil_runs if r["case"] == big["case"]}
        py = [r for r in runs if r.get("status") == "ok" and r["case"] == big["case"]
              and r["backend"] == "python"]
        if py:
            per["python"] = {"ui_stall_max_seconds": py[0]["ui_stall_max_seconds"],
                             "factor_max_seconds": py[0]["backend_calls"].get("factor_max_seconds")}
        per.update({r["backend"]: {"ui_stall_max_seconds": r["ui_stall_max_seconds"], "host": r["host"]}
                    for r in runs if r.get("status") == "ok" and r.get("host") and r["case"] == big["case"]})

        def describe(b, v):
            stall = f"`{b}`: UI stall {v['ui_stall_max_seconds']:.3f} s"
            if "longest_call" in v:
                return f"{stall}, longest libigl call {v['longest_call']} {v['longest_call_seconds']:.3f} s"
            if v.get("host"):
                return f"{stall} in this process (as the add-on solves: every libigl call holds the child's GIL)"
            return f"{stall} (longest SuperLU factor {_f(v.get('factor_max_seconds'))} s, GIL released)"

        text = "; ".join(describe(b, v) for b, v in per.items())
        return {"case": big["case"], "n_triangles": big["n_triangles"], "per_backend": per,
                "summary": f"{big['case']} ({big['n_triangles']} triangles): {text}. "
                           f"Limit inside the loop: {GIL_LIMIT} s."}
    return None


def decide(runs):
    """The evidence behind ``get_backend("auto")``, in words."""
    ok = {(r["case"], r["backend_requested"]): r for r in runs if r.get("status") == "ok"}
    igl = [r for (c, b), r in ok.items() if b == "igl"]
    if not igl:
        return "No igl runs: auto = python."
    over = [r for r in igl if r["igl"]["longest_call_seconds"] > GIL_LIMIT]
    ratios = sorted(r["backend_calls"].get("factor_seconds", 0) / c["backend_calls"]["factor_seconds"]
                    for r in igl if (c := ok.get((r["case"], "python")))
                    and c["backend_calls"].get("factor_seconds"))
    s = (f"Time inside factor(), igl / python: {ratios[0]:.2f}-{ratios[-1]:.2f}x over {len(ratios)} "
         f"cases (median {ratios[len(ratios) // 2]:.2f}x). " if ratios else "")
    s += (f"A single libigl call holds the GIL longer than {GIL_LIMIT} s on "
          f"{', '.join(r['case'] + ' (' + r['igl']['longest_call'] + ' ' + format(r['igl']['longest_call_seconds'], '.3f') + ' s)' for r in over) or 'no case'}. ")
    topo = {b: max((r["backend_calls"].get("topology_seconds", 0) for (c, bb), r in ok.items() if bb == b),
                   default=None) for b in ("python", "igl", "auto")}
    auto = [r for (c, b), r in ok.items() if b == "auto"]
    name = auto[0]["backend"] if auto else "igl+superlu"
    auto_ratios = sorted(r["backend_calls"].get("factor_seconds", 0) / c["backend_calls"]["factor_seconds"]
                         for r in auto if (c := ok.get((r["case"], "python")))
                         and c["backend_calls"].get("factor_seconds"))
    if over:
        s += (f"So auto = {name}: libigl topology (once per solve, outside the loop; the same "
              "arrays, longest topology build "
              f"{_f(topo['auto'])} s vs numpy {_f(topo['python'])} s) and no libigl factorization. ")
    else:
        s += f"No libigl call exceeded the limit; auto = {name}. "
    if name == "igl+cholmod" and auto_ratios:
        s += (f"CHOLMOD (cvxopt): time inside factor(), auto / "
              f"python (SuperLU) {auto_ratios[0]:.2f}-{auto_ratios[-1]:.2f}x (median "
              f"{auto_ratios[len(auto_ratios) // 2]:.2f}x); it holds the GIL, so the add-on "
              "solves in a child process (`igl in a child process` rows: the UI's stall).")
    elif auto_ratios:
        s += "SciPy SuperLU for every factorization inside the loop (it releases the GIL)."
    return s


if __name__ == "__main__":
    sys.exit(main())
