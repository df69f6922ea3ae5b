"""Side-by-side renders of every method per case: ``results/renders/<case>.png``.

    .venv/bin/python bench/render.py                          # every case with a <case>.json
    .venv/bin/python bench/render.py --cases beetle,gingerman --size 320 --samples 16
    .venv/bin/python bench/render.py --cases cylinder --compute-missing   # re-run missing peers
    .venv/bin/python bench/render.py --cases cylinder --compute-missing arap,laplacian

Panels, left to right: rest | ours | arap | laplacian | shapeop | elastic, each labelled with the
method and its landmark max error (diag 100) and dH p99 from ``<case>.json``. The deformed
shapes are read from ``<case>.vertices.npy`` (ours) and ``<case>.<method>.vertices.npy`` (peers),
written by ``bench/run.py --save-vertices``. A method without a file gets a grey "not run" panel;
``--compute-missing`` first re-runs a missing peer with the best variant's config recorded in
the JSON (one solve, not the sweep) and saves its vertices (ours is never re-solved here).

Rendering: the ``bpy`` module headless, Cycles on the CPU (``tools/demo.py``'s ``setup_render``:
low samples, OpenImageDenoise when built in), one orthographic camera per case framing all
panels' shapes together, so the panels share the scale. Yellow dots mark the landmark targets
(at most 60 of them, evenly subsampled), blue dots the fixed vertices (at most 60); the faces carry a
checker of the rest positions (``checker_colors``) so in-plane stretch and twist show. Labels are
drawn with Pillow.
"""

import argparse
import importlib.util
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

RESULTS = ROOT / "bench" / "results"
METHODS = ("rest", "ours", "arap", "laplacian", "shapeop", "elastic")
LABEL_H = 34          # label band height in pixels (two lines)

# View per case: (direction from the shape towards the camera, up vector). Default: y up, front.
VIEWS = {
    "squarespike": ((0.4, -1.0, 0.7), (0, 0, 1)),
    "sphere": ((1.0, -0.8, 0.6), (0, 0, 1)),
    "tube": ((0.15, -1.0, 0.35), (0, 0, 1)),
    "bunny_grow": ((-1.0, 0.3, 0.7), (0, 1, 0)),
    "bunny_grow2": ((-1.0, 0.3, 0.7), (0, 1, 0)),
    "bunny_ears": ((-0.3, 0.3, 1.0), (0, 1, 0)),
    "cylinder": ((1.0, -1.0, 0.3), (0, 0, 1)),
    "cactus": ((1.0, -1.0, 0.3), (0, 0, 1)),
    "bar": ((1.0, -1.0, 0.3), (0, 0, 1)),
    "plane": ((0.3, -1.0, 0.9), (0, 0, 1)),
    "beetle": ((1.0, 0.5, 0.35), (0, 1, 0)),
    "beetle_fig10": ((1.0, 0.5, 0.35), (0, 1, 0)),
    "checkerboard": ((0.0, -0.6, 1.0), (0, 1, 0)),
    "gingerman": ((0.0, 0.0, 1.0), (0, 1, 0)),
    "armadillo": ((0.3, 0.2, 1.0), (0, 1, 0)),
}
DEFAULT_VIEW = ((0.5, 0.4, 1.0), (0, 1, 0))
# Checker cell size per case (rest coordinates); default 1/12 of the bounding-box diagonal.
CHECKER = {"checkerboard": 0.1, "squarespike": 0.1}


def _import_demo():
    """``tools/demo.py`` as a module (its scene helpers; importing it imports ``bpy``)."""
    spec = importlib.util.spec_from_file_location("plastic_deform_tools_demo",
                                                  ROOT / "tools" / "demo.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def vertices_file(results, case, method):
    """Where ``bench/run.py --save-vertices`` writes the shape of ``method`` on ``case``."""
    name = f"{case}.vertices.npy" if method == "ours" else f"{case}.{method}.vertices.npy"
    return Path(results) / name


def _summary(data, method):
    """(landmark max diag100, dH p99) of ``method`` from a case JSON, or (None, None)."""
    if data is None:
        return None, None
    d = data if method == "ours" else (data.get("peers") or {}).get(method)
    if not d or d.get("status") not in (None, "ok"):
        return None, None
    lm = (d.get("landmark_error_diag100") or {}).get("max")
    p99 = (((d.get("metrics") or {}).get("curvature_change")) or {}).get("p99")
    return lm, p99


def compute_missing(case, data, results, methods):
    """Re-run each missing peer of ``methods`` once with its best recorded config; save it.
    Writes ``<case>.<method>.rerun.json`` (config, seconds, dH p99 of the re-run) next to it, so
    the panel can say when the re-run differs from the recorded sweep."""
    from bench import peers
    from bench.run import quality

    for m in methods:
        if m in ("rest", "ours") or vertices_file(results, case.name, m).is_file():
            continue
        p = ((data or {}).get("peers") or {}).get(m)
        if not p or p.get("status") != "ok" or p.get("config") is None:
            continue
        t = time.perf_counter()
        r = peers.run_peer(m, case, p["config"])
        np.save(vertices_file(results, case.name, m), r.vertices)
        q = quality(case, r.vertices)
        p99 = q["metrics"]["curvature_change"]["p99"]
        rerun = {"config": p["config"], "seconds": time.perf_counter() - t, "dH_p99": p99,
                 "landmark_error_max": q["landmark_error_diag100"]["max"]}
        (Path(results) / f"{case.name}.{m}.rerun.json").write_text(json.dumps(rerun, indent=1))
        print(f"  {case.name}/{m}: recomputed best config {p['config']} in "
              f"{time.perf_counter() - t:.1f} s, dH p99 {p99:.4g} (recorded "
              f"{_summary(data, m)[1]:.4g})", file=sys.stderr)


def checker_colors(name, V, F):
    """(m, 4) RGBA per face: a 3D checker on the rest positions (cell = ``CHECKER[name]`` or
    1/12 of the bounding-box diagonal), so in-plane stretch and twist show in every panel."""
    cell = CHECKER.get(name) or np.linalg.norm(np.ptp(V, axis=0)) / 12.0
    c = V[F].mean(1)
    parity = np.floor((c - V.min(0)) / cell + 1e-6).astype(np.int64).sum(1) % 2
    light, dark = np.array([0.88, 0.88, 0.9, 1.0]), np.array([0.16, 0.27, 0.6, 1.0])
    return np.where(parity[:, None] == 0, light, dark)


def _camera_frame(direction, up):
    d = np.asarray(direction, float)
    d /= np.linalg.norm(d)
    x = np.cross(up, d)
    x /= np.linalg.norm(x)
    y = np.cross(d, x)
    return x, y, d            # camera right, up, backward (-view direction)


def _subsample(idx, k=60):
    idx = np.asarray(idx, dtype=np.int64)
    if len(idx) <= k:
        return idx
    return idx[np.linspace(0, len(idx) - 1, k).round().astype(np.int64)]


def render_case(case, shapes, out_png, labels, size=320, samples=16, threads=0, view=None):
    """Render ``shapes`` ({method: (n, 3) array or None}, in METHODS order) of ``case`` into one
    labelled PNG strip ``out_png``; returns its path. ``view``: (direction towards the camera,
    up), by default the case's from VIEWS."""
    demo = _import_demo()
    import bpy
    from mathutils import Matrix
    from PIL import Image, ImageDraw, ImageFont

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    demo.setup_render(scene, samples, (size, size))
    scene.cycles.use_adaptive_sampling = False
    scene.render.film_transparent = False
    if threads:
        scene.render.threads_mode = 'FIXED'
        scene.render.threads = threads
    world = bpy.data.worlds.new("bench")
    world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0.9, 0.9, 0.92, 1.0)
    bg.inputs["Strength"].default_value = 0.6
    scene.world = world

    V0, F = case.vertices, case.triangles
    present = {m: x for m, x in shapes.items() if x is not None}
    allpts = np.concatenate(list(present.values()) + [case.targets])
    direction, up = view or VIEWS.get(case.name, DEFAULT_VIEW)
    cx, cy, cz = _camera_frame(direction, np.asarray(up, float))
    center = (allpts.min(0) + allpts.max(0)) / 2
    rel = allpts - center
    px, py, pz = rel @ cx, rel @ cy, rel @ cz
    half = max(np.abs(px).max(), np.abs(py).max()) * 1.08 + 1e-9
    depth = np.ptp(pz) + 2 * half

    cam_data = bpy.data.cameras.new("cam")
    cam_data.type = 'ORTHO'
    cam_data.ortho_scale = 2 * half
    cam_data.clip_start = 1e-3 * depth
    cam_data.clip_end = 4 * depth
    cam = bpy.data.objects.new("cam", cam_data)
    R = np.c_[cx, cy, cz]
    pos = center + cz * (pz.max() + depth)
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, pos
    cam.matrix_world = Matrix(M.tolist())
    scene.collection.objects.link(cam)
    scene.camera = cam

    sun_data = bpy.data.lights.new("sun", 'SUN')
    sun_data.energy = 3.0
    sun = bpy.data.objects.new("sun", sun_data)
    Ls = _camera_frame(cz + 0.6 * cy + 0.4 * cx, cy)
    Ml = np.eye(4)
    Ml[:3, :3] = np.c_[Ls]
    sun.matrix_world = Matrix(Ml.tolist())
    scene.collection.objects.link(sun)

    obj = demo.new_object("shape", V0, F.tolist())
    demo.shade_smooth(obj)
    attr = obj.data.attributes.new("bench_checker", 'FLOAT_COLOR', 'FACE')
    attr.data.foreach_set("color", checker_colors(case.name, V0, F).ravel())
    obj.data.materials.append(demo.material("surface", (0.55, 0.62, 0.75), roughness=0.45,
                                            attribute="bench_checker"))
    r = 0.012 * 2 * half
    yellow = demo.material("target", (1.0, 0.8, 0.0), emission=2.0)
    blue = demo.material("fixed", (0.1, 0.3, 1.0), emission=1.0)
    for k in _subsample(np.arange(len(case.landmarks))):
        demo.marker(f"target{k}", tuple(case.targets[k]), r, yellow)
    for k, i in enumerate(_subsample(case.fixed)):
        demo.marker(f"fixed{k}", tuple(V0[i]), r * 0.8, blue)

    try:
        font = ImageFont.load_default(size=13)
    except TypeError:                      # Pillow < 10.1
        font = ImageFont.load_default()
    strip = Image.new("RGB", (size * len(shapes), size + LABEL_H), (255, 255, 255))
    draw = ImageDraw.Draw(strip)
    with tempfile.TemporaryDirectory() as tmp:
        for p, (m, x) in enumerate(shapes.items()):
            if x is None:
                panel = Image.new("RGB", (size, size), (200, 200, 200))
                ImageDraw.Draw(panel).text((size // 2, size // 2), "not run", fill=(80, 80, 80),
                                           font=font, anchor="mm")
            else:
                obj.data.vertices.foreach_set("co", np.asarray(x, np.float64).ravel())
                obj.data.update()
                scene.render.filepath = os.path.join(tmp, f"{p}.png")
                bpy.ops.render.render(write_still=True)
                panel = Image.open(scene.render.filepath).convert("RGB")
                panel.load()
            strip.paste(panel, (p * size, LABEL_H))
            line1, line2 = labels.get(m, (m, ""))
            draw.text((p * size + 6, 3), line1, fill=(0, 0, 0), font=font)
            draw.text((p * size + 6, 18), line2, fill=(60, 60, 60), font=font)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    strip.save(out_png)
    return out_png


def _fmt(v):
    return "-" if v is None else f"{v:.3g}"


def render(name, results=RESULTS, out=None, size=320, samples=16, methods=METHODS,
           compute=(), threads=0):
    """Render case ``name`` from the files in ``results``; returns the PNG path. ``compute``:
    peers to re-run first (best recorded config) when their vertices file is missing."""
    from bench.cases import get_case

    results = Path(results)
    case = get_case(name)
    jp = results / f"{name}.json"
    data = json.loads(jp.read_text()) if jp.is_file() else None
    if compute:
        compute_missing(case, data, results, [m for m in methods if m in compute])
    shapes, labels = {}, {}
    for m in methods:
        if m == "rest":
            shapes[m] = case.vertices
            labels[m] = (f"{name}: rest", f"{case.n_vertices} V / {case.n_triangles} F")
            continue
        f = vertices_file(results, name, m)
        x = np.load(f) if f.is_file() else None
        if x is not None and x.shape != case.vertices.shape:
            print(f"  {f.name}: shape {x.shape} != {case.vertices.shape}, skipped", file=sys.stderr)
            x = None
        shapes[m] = x
        lm, p99 = _summary(data, m)
        labels[m] = (m, f"lm {_fmt(lm)}  dH p99 {_fmt(p99)}")
        rr = Path(results) / f"{name}.{m}.rerun.json"
        if x is not None and rr.is_file():       # the picture is a re-run: say so if it differs
            r = json.loads(rr.read_text())
            if p99 is None or abs(r["dH_p99"] - p99) > 0.01 * abs(p99):
                labels[m] = (f"{m} (re-run: lm {_fmt(r['landmark_error_max'])} "
                             f"dH p99 {_fmt(r['dH_p99'])})", labels[m][1] + " recorded")
    out = Path(out) if out else results / "renders"
    return render_case(case, shapes, out / f"{name}.png", labels, size=size, samples=samples,
                       threads=threads)


def main(argv=None):
    from bench.cases import CASES

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", help="comma-separated (default: every case with a results JSON)")
    p.add_argument("--results", default=os.fspath(RESULTS), help="folder of the JSON/npy files")
    p.add_argument("--out", help="output folder (default: <results>/renders)")
    p.add_argument("--size", type=int, default=320, help="panel width = height in pixels")
    p.add_argument("--samples", type=int, default=16, help="Cycles samples per panel")
    p.add_argument("--threads", type=int, default=0, help="render threads (0: all cores)")
    p.add_argument("--methods", default=",".join(METHODS), help="panels, in order")
    p.add_argument("--compute-missing", nargs="?", const=",".join(METHODS[2:]), default="",
                   metavar="M1,M2", help="re-run missing peers (all, or the listed ones) once "
                   "with their best recorded config")
    args = p.parse_args(argv)
    if args.cases:
        names = [c.strip() for c in args.cases.split(",") if c.strip()]
    else:
        names = [c for c in CASES if (Path(args.results) / f"{c}.json").is_file()]
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    for name in names:
        t = time.perf_counter()
        compute = [m.strip() for m in args.compute_missing.split(",") if m.strip()]
        png = render(name, args.results, args.out, args.size, args.samples, methods,
                     compute, args.threads)
        print(f"{png} ({time.perf_counter() - t:.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
