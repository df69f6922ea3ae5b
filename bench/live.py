"""Live-mode latency: how long after a small drag the converged shape is back (issue 7).

    python bench/live.py [--sizes 4,5] [--drags 3] [--out bench/results]

For an icosphere of 20·4^s triangles (s = 4: 5120, s = 5: 20480), one pole pulled out by 30% of
the radius with the opposite pole anchored, it runs a cold solve in a solver process
(``solver.worker.Child``, what the add-on runs), then ``--drags`` small drags of the landmark
(1% of the size each), each warm-started from the previous result in the same process, which
keeps the set-up and factors (``solver.reuse``). As in the add-on, a drag's solve starts
:data:`PAUSE` after the previous result (Live mode's debounce), time the process uses to ready
the next drag's pieces (``Reuse.finish``). Measured per drag: wall seconds from sending
the request to receiving the result (what the artist waits for), iterations, Newton steps, and
the solver's own timing breakdown. Targets (issue 17): 5k triangles <= 0.2 s, 20k <= 1 s.
Writes ``live.json`` and ``live.md`` into ``--out``.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

from bench.cases import icosphere  # noqa: E402
from bench.run import machine_info  # noqa: E402
from plastic_deform.solver import Settings  # noqa: E402
from plastic_deform.solver.worker import Child  # noqa: E402

TARGETS = {5120: 0.2, 20480: 1.0}  # triangles -> seconds (issue 17)
PAUSE = 0.3  # operators/live.py's DEBOUNCE: a live solve starts that long after the last change


def _solve(child, request):
    t = time.perf_counter()
    kind, result = list(child.solve(request))[-1][:2]
    if kind != "done":
        raise result
    return result, time.perf_counter() - t


def _row(result, seconds):
    t = result.timings
    return {"seconds": seconds, "iterations": result.iterations[-1].index,
            "newton_steps": t.get("newton_count", 0),
            "chord_steps": t.get("chord_count", 0), "converged": result.converged,
            "landmark_error_diag100": result.landmark_error_diag100,
            "solver_seconds": result.total_seconds,
            "timings": dict(t)}


def run_size(subdivisions, drags):
    """Cold solve, then ``drags`` warm re-solves after 1% drags, all in one solver process."""
    V, F = icosphere(subdivisions)
    top, bottom = int(np.argmax(V[:, 2])), int(np.argmin(V[:, 2]))
    size = float(np.linalg.norm(V.max(0) - V.min(0)))
    target = V[top] * 1.3
    child = Child()
    try:
        base = dict(vertices=V, triangles=F, landmarks=np.array([top]), fixed=np.array([bottom]),
                    settings=Settings())
        cold, cold_s = _solve(child, dict(base, targets=target[None]))
        rows, state = [], cold.plastic
        for _ in range(drags):
            time.sleep(PAUSE)
            target = target + np.array([0.01 * size, 0.0, 0.0])
            warm, secs = _solve(child, dict(base, targets=target[None], warm_start=state))
            rows.append(_row(warm, secs))
            state = warm.plastic
    finally:
        child.close()
    m = len(F)
    worst = max(r["seconds"] for r in rows)
    goal = TARGETS.get(m)
    return {"triangles": m, "vertices": len(V), "cold": _row(cold, cold_s), "drags": rows,
            "worst_drag_seconds": worst, "target_seconds": goal,
            "target_met": None if goal is None else worst <= goal}


def markdown(results):
    lines = ["# Live mode: converged shape after a small drag (`bench/live.py`)", "",
             "Icosphere, one pole pulled 30% out, opposite pole anchored; then 1% drags, each "
             "warm-started in the same solver process (set-up and factors reused).", "",
             "A chord step solves with the factor the previous solve kept (no stiffness matrix "
             "factored); a Newton step factors a new one.", "",
             "| triangles | cold s (it) | drag s (it, Newton, chord) | target s | met |",
             "|---|---|---|---|---|"]
    for r in results:
        drags = ", ".join(f"{d['seconds']:.2f} ({d['iterations']}, {d['newton_steps']}, "
                          f"{d['chord_steps']})" for d in r["drags"])
        lines.append(f"| {r['triangles']} | {r['cold']['seconds']:.1f} ({r['cold']['iterations']}) | "
                     f"{drags} | {r['target_seconds'] or '-'} | "
                     f"{'-' if r['target_met'] is None else 'yes' if r['target_met'] else 'no'} |")
    d = results[-1]["drags"][-1]["timings"]
    lines += ["", "Last drag of the largest mesh, seconds: " + ", ".join(
        f"{k} {v:.2f}" for k, v in d.items() if not k.endswith("_count") and isinstance(v, float))]
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="4,5", help="icosphere subdivisions (4: 5120 triangles)")
    ap.add_argument("--drags", type=int, default=3)
    ap.add_argument("--out", type=Path, default=HERE / "results")
    args = ap.parse_args(argv)
    results = []
    for s in (int(x) for x in args.sizes.split(",")):
        print(f"icosphere s={s} ...", file=sys.stderr, flush=True)
        results.append(run_size(s, args.drags))
    args.out.mkdir(parents=True, exist_ok=True)
    payload = {"machine": machine_info(), "results": results}
    (args.out / "live.json").write_text(json.dumps(payload, indent=1, default=float))
    (args.out / "live.md").write_text(markdown(results))
    print(markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
