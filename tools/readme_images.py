"""The README's pictures of single edits: rest | result, rendered like ``bench/render.py``.

    .venv/bin/python tools/readme_images.py surface            # docs/images/surface.png
    .venv/bin/python tools/readme_images.py symmetry --threads 1

Each picture solves its benchmark case (``bench/cases.py``) with the default settings and
renders the rest shape and the result side by side with ``bench.render.render_case`` (Cycles on
the CPU through the ``bpy`` module; yellow dots: the targets, blue: the anchors).
"""

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))                 # `import bench`

#: picture -> (benchmark case, view: direction towards the camera and up, or None for the
#: case's view in bench/render.py)
PICTURES = {"surface": ("suzanne_face", ((0.45, -1.0, 0.3), (0, 0, 1))),
            "symmetry": ("suzanne_ears_sym", None)}


def make(picture, out_dir=ROOT / "docs" / "images", size=320, samples=16, threads=0):
    """Solve and render ``picture`` (a key of PICTURES); returns the PNG path."""
    from bench.cases import get_case
    from bench.render import render_case
    from plastic_deform.solver import Settings, solve

    name, view = PICTURES[picture]
    case = get_case(name)
    landmarks = case.points if case.points is not None else case.landmarks
    result = solve(case.vertices, case.triangles, landmarks, case.targets, fixed=case.fixed,
                   settings=Settings(**case.settings))
    labels = {"rest": (f"{case.name}: rest", f"{case.n_vertices} V / {case.n_triangles} F"),
              "ours": ("ours", f"lm {result.landmark_error_diag100:.3g}")}
    shapes = {"rest": case.vertices, "ours": np.asarray(result.vertices)}
    return render_case(case, shapes, Path(out_dir) / f"{picture}.png", labels, size=size,
                       samples=samples, threads=threads, view=view)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("pictures", nargs="+", choices=sorted(PICTURES))
    p.add_argument("--out", default=str(ROOT / "docs" / "images"), help="output folder")
    p.add_argument("--size", type=int, default=320, help="panel width = height in pixels")
    p.add_argument("--samples", type=int, default=16, help="Cycles samples per panel")
    p.add_argument("--threads", type=int, default=0, help="render threads (0: all cores)")
    args = p.parse_args(argv)
    for picture in args.pictures:
        out = make(picture, args.out, args.size, args.samples, args.threads)
        print(f"{out} ({out.stat().st_size // 1024} KB)", flush=True)


if __name__ == "__main__":
    sys.exit(main())
