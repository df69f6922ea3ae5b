"""Generate tools/demo/bunny_grow.json: the paper's Fig. 17c "growing bunny" setup.

    python tools/make_demo_landmarks.py [--mesh tools/demo/bunny.off] [--out tools/demo/bunny_grow.json]

The choice, made in code so that it is reproducible:
- The bunny (libigl tutorial data, Stanford bunny, 3485 vertices) is y-up: its flat base is at
  y = min and the ears reach y = max (verified: the bottom 0.6% of the height holds the broad
  base under the paws; the top vertex sits on the tip of the upright ear).
- Anchor ("fixed"): the lowest vertex along y, on the base under the front paws (the head points
  to -x). One anchor: the solver gets the rotations about it as free rigid modes.
- Landmark: the highest vertex along y, the tip of an ear, moved to where a uniform scale by
  ``--scale`` (1.5) about the anchor puts it: ``target = anchor + 1.5 (ear - anchor)``.
- Settings: ``{"mode": "grow"}`` so that the plastic stretch is not pulled back to identity: a
  uniform growth has a zero plastic Laplacian, so the expected answer is the 1.5x scaled bunny.
"""

import argparse
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))

UP = 1  # y


def grow_landmarks(vertices, scale=1.5, up=UP):
    """``(landmarks JSON dict, anchor index, ear index)`` for a uniform growth about the lowest vertex."""
    v = np.asarray(vertices, dtype=np.float64)
    anchor = int(np.argmin(v[:, up]))
    ear = int(np.argmax(v[:, up]))
    target = v[anchor] + scale * (v[ear] - v[anchor])
    data = {
        "landmarks": [{"vertex": ear, "target": [float(c) for c in target]}],
        "fixed": [anchor],
        "settings": {"mode": "grow"},
    }
    return data, anchor, ear


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", default=os.path.join(HERE, "demo", "bunny.off"))
    parser.add_argument("--out", default=os.path.join(HERE, "demo", "bunny_grow.json"))
    parser.add_argument("--scale", type=float, default=1.5)
    args = parser.parse_args(argv)
    try:
        from plastic_deform.solver.mesh import read_mesh
    except ImportError:  # outside the venvs: import the solver package from the checkout
        sys.path.insert(0, os.path.dirname(HERE))
        from solver.mesh import read_mesh
    vertices, _ = read_mesh(args.mesh)
    data, anchor, ear = grow_landmarks(vertices, args.scale)
    with open(args.out, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=1)
        f.write("\n")
    print(f"anchor {anchor} at {vertices[anchor].tolist()}, ear tip {ear} at {vertices[ear].tolist()} "
          f"-> {data['landmarks'][0]['target']}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
