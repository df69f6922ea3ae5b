"""Histograms of the per-vertex mean-curvature change dH, one PNG per case, every method overlaid.

    python bench/plots.py [RESULTS_DIR]        # writes RESULTS_DIR/plots/<case>_dH.png

Reads only the case JSON files (``metrics.curvature_change_histogram`` of our method and of each
peer's best variant, on the shared log bins ``bench.metrics.DH_EDGES``), so plots can be redrawn
without solving again. A method whose result has no histogram (results written before it was
recorded) is drawn as vertical lines at its mean, p99 and max. Needs matplotlib
(``requirements/bench.txt``).
"""

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

COLORS = {"ours": "black", "arap": "tab:red", "laplacian": "tab:blue", "shapeop": "tab:green",
          "elastic": "tab:purple"}


def method_results(data):
    """``[(method, result dict)]`` with status ok: ours (the file's top level) then the peers."""
    out = [("ours", data)] if data.get("status") == "ok" else []
    out += [(m, p) for m, p in (data.get("peers") or {}).items() if p.get("status") == "ok"]
    return out


def _label(method, r):
    lm = r["landmark_error_diag100"]["max"]
    dh = r["metrics"]["curvature_change"]
    cfg = r.get("config")
    name = method + (f" {cfg}" if cfg else "")
    return f"{name}: p99 {dh['p99']:.3g}, lm err {lm:.2g}"


def plot_case(data, path):
    """Draw one case's dH histograms (fraction of interior vertices per log bin) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    for method, r in method_results(data):
        m = r["metrics"]
        color = COLORS.get(method, "gray")
        h = m.get("curvature_change_histogram")
        if h:
            edges, counts = np.asarray(h["edges"]), np.asarray(h["counts"], float)
            frac = counts / max(m["curvature_change"]["n"], 1)
            ax.stairs(frac, edges, color=color, lw=1.8, label=_label(method, r))
        else:
            ax.plot([], [], color=color, lw=1.8,
                    label=_label(method, r) + " (no histogram: mean dotted, max dash-dot)")
            for k, ls in (("mean", ":"), ("max", "-.")):
                ax.axvline(m["curvature_change"][k], color=color, ls=ls, lw=1.2)
        ax.axvline(m["curvature_change"]["p99"], color=color, ls="--", lw=1.0)
    ax.set_xscale("log")
    ax.set_xlabel("|change of mean curvature| per interior vertex (mesh scaled to unit diagonal)")
    ax.set_ylabel("fraction of vertices")
    ax.set_title(f"{data['case']}: change of mean curvature per method (dashed: p99)", fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_plots(results_dir=None):
    """One ``plots/<case>_dH.png`` per case JSON in ``results_dir``; returns the paths."""
    results_dir = Path(results_dir or HERE / "results")
    out = []
    for p in sorted(results_dir.glob("*.json")):
        data = json.loads(p.read_text())
        if isinstance(data, dict) and "case" in data and method_results(data):
            out.append(plot_case(data, results_dir / "plots" / f"{data['case']}_dH.png"))
    return out


if __name__ == "__main__":
    for path in write_plots(sys.argv[1] if len(sys.argv) > 1 else None):
        print(path)
