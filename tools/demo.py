"""The Plastic Deform demo in Blender: the same pull on the bunny as a local edit and as growth (Fig. 17c).

    .venv/bin/python tools/demo.py [--out DIR] [--samples N] [--no-render]        # bpy module (make demo)
    blender -b --factory-startup --python tools/demo.py -- [--out DIR] ...        # a real Blender 4.2+

Steps, all through the add-on's own operators: import ``tools/demo/bunny.off`` (the solver's
``read_mesh`` -> ``mesh.from_pydata``), register the add-on from this checkout, Edit Mode, select
the ear tips and the foot anchor with bmesh, ``plastic_deform.add_landmarks()``, set the anchor
flag on the foot's landmark, move the ear Empties to their targets (from
``tools/demo/bunny_grow.json``; the second ear's target is the same 1.5x growth about the anchor),
``plastic_deform.solve('EXEC_DEFAULT')`` twice (each prints one line per iteration): in Grow mode
(shape key "Plastic Deform": the whole bunny grows 1.5x) and in Edit mode (key "Plastic Edit":
the ears stretch to the same targets, the body keeps its size). Then it saves ``out/demo.blend``
and renders ``out/demo.png`` with Cycles on the CPU: before, edit, grow from left to right (the
results colored by the "Plastic Stretch" attribute: red = grown); yellow spheres are the landmark
vertices, green spheres their targets, the blue spheres the anchor.

In a real Blender the solver needs scipy: point PLASTIC_DEFORM_SITE at a Python 3.11
site-packages that has it (e.g. ``.venv/lib/python3.11/site-packages``); it is appended to
sys.path so Blender's own numpy wins.
"""

import argparse
import importlib.util
import json
import math
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
MESH = os.path.join(HERE, "demo", "bunny.off")
LANDMARKS = os.path.join(HERE, "demo", "bunny_grow.json")
SECOND_EAR = 1207  # tip of the other ear (highest vertex of the second ear cluster)
SCALE = 1.5  # the growth of bunny_grow.json: target = anchor + 1.5 (ear - anchor)

if "bpy" not in sys.modules:  # the bpy module: keep the user's Blender config untouched
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="plastic_deform_demo_"))

import bpy  # noqa: E402
import bmesh  # noqa: E402  (the bpy module makes bmesh importable only after bpy)
import numpy as np  # noqa: E402
from mathutils import Vector  # noqa: E402


def parse_args():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else (
        sys.argv[1:] if not bpy.app.binary_path else [])
    p = argparse.ArgumentParser(description="Plastic Deform demo: grow the bunny, render before/after")
    p.add_argument("--out", default=os.path.join(REPO, "out"), help="output directory (default out/)")
    p.add_argument("--samples", type=int, default=16, help="Cycles samples (default 16)")
    p.add_argument("--resolution", type=int, nargs=2, default=(960, 540), metavar=("W", "H"))
    p.add_argument("--max-iters", type=int, default=None, help="cap the solver iterations")
    p.add_argument("--no-render", action="store_true", help="solve and save the .blend only")
    p.add_argument("--single-ear", action="store_true", help="only the landmark of bunny_grow.json")
    return p.parse_args(argv)


def import_addon():
    """``plastic_deform`` from this checkout: the venv has it on sys.path (a .pth symlink farm);
    in a real Blender build the same symlink farm in a temp dir."""
    try:
        import plastic_deform
    except ImportError:
        farm = tempfile.mkdtemp(prefix="plastic_deform_path_")
        os.symlink(REPO, os.path.join(farm, "plastic_deform"))
        sys.path.insert(0, farm)
        site = os.environ.get("PLASTIC_DEFORM_SITE")
        if site:
            sys.path.append(site)
        import plastic_deform
    if importlib.util.find_spec("scipy") is None:
        raise SystemExit("demo: scipy is not importable. In a real Blender set PLASTIC_DEFORM_SITE="
                         "<repo>/.venv/lib/python3.11/site-packages (run `make .venv/.requirements` "
                         "first), or install the extension zip, which bundles scipy.")
    return plastic_deform


def new_object(name, verts, faces):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts.tolist(), [], faces)
    mesh.validate()
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def select_only(obj):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


def add_landmarks(obj, vertices):
    """The artist's way: Edit Mode, select the vertices (bmesh), Add Landmarks."""
    select_only(obj)
    bpy.ops.object.mode_set(mode='EDIT')
    bm = bmesh.from_edit_mesh(obj.data)
    wanted = set(vertices)
    for v in bm.verts:
        v.select = v.index in wanted
    bm.select_flush(True)
    bmesh.update_edit_mesh(obj.data)
    assert bpy.ops.plastic_deform.add_landmarks() == {'FINISHED'}
    bpy.ops.object.mode_set(mode='OBJECT')
    from plastic_deform.operators import data
    return {e.plastic_landmark.vertex: e for e in data.landmark_empties(obj)}


# ---------------------------------------------------------------------------------------------
# Scene dressing for the picture


def material(name, color, emission=0.0, roughness=0.5, attribute=None):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    if emission:
        bsdf.inputs["Emission Color"].default_value = (*color, 1.0)
        bsdf.inputs["Emission Strength"].default_value = emission
    if attribute:  # face colors written by the solve, softened toward white
        attr = nodes.new("ShaderNodeAttribute")
        attr.attribute_name = attribute
        mix = nodes.new("ShaderNodeMix")
        mix.data_type = 'RGBA'
        mix.inputs["Factor"].default_value = 0.15
        links.new(attr.outputs["Color"], mix.inputs["A"])
        mix.inputs["B"].default_value = (1.0, 1.0, 1.0, 1.0)
        links.new(mix.outputs["Result"], bsdf.inputs["Base Color"])
    return mat


def marker(name, location, radius, mat):
    mesh = bpy.data.meshes.new(name)
    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=24, v_segments=12, radius=radius)
    for f in bm.faces:
        f.smooth = True
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new(name, mesh)
    obj.location = location
    obj.data.materials.append(mat)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def shade_smooth(obj):
    obj.data.polygons.foreach_set("use_smooth", [True] * len(obj.data.polygons))


def world_points(obj, local):
    m = np.array(obj.matrix_world)
    return local @ m[:3, :3].T + m[:3, 3]


def dress(panels, rest_world, target_world, anchor_world, radius):
    """``panels``: [(object, label, offset Vector, shown vertices (n, 3) world, is_result)] side
    by side; markers of the landmarks (before only), targets and anchor on each."""
    scene = bpy.context.scene
    m_result = material("After", (0.8, 0.8, 0.8), roughness=0.45, attribute="Plastic Stretch")
    m_before = material("Before", (0.32, 0.45, 0.65), roughness=0.45)
    m_land = material("Landmark", (1.0, 0.45, 0.05), emission=0.6)
    m_target = material("Target", (0.1, 0.85, 0.2), emission=0.6)
    m_anchor = material("Anchor", (0.1, 0.35, 1.0), emission=0.6)
    pts = []
    for ob, label, offset, shown, result in panels:
        shade_smooth(ob)
        ob.data.materials.clear()
        ob.data.materials.append(m_result if result else m_before)
        for i, (p, t) in enumerate(zip(rest_world, target_world)):
            if not result:
                marker(f"{label} Landmark {i}", Vector(p) + offset, radius, m_land)
            marker(f"{label} Target {i}", Vector(t) + offset, radius * (1.15 if result else 1), m_target)
        marker(f"{label} Anchor", Vector(anchor_world) + offset, radius, m_anchor)
        pts += [shown, target_world + np.array(offset)]

    # Frame every panel (the results from their solved vertices) and the targets.
    pts = np.vstack(pts)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    floor_z = lo[2]
    size = float((hi - lo).max())
    m_text = material("Label", (0.01, 0.01, 0.012), roughness=1.0)
    for ob, text, _offset, shown, _result in panels:
        xs = shown[:, 0]
        curve = bpy.data.curves.new(text, 'FONT')
        curve.body = text
        curve.align_x = 'CENTER'
        curve.size = 0.045 * size
        curve.extrude = 0.004 * size
        label = bpy.data.objects.new(f"Label {text.split(':')[0]}", curve)
        label.location = ((xs.min() + xs.max()) / 2, lo[1] - 0.12 * size, floor_z + 0.004 * size)
        label.rotation_euler = (math.radians(90), 0, 0)
        label.data.materials.append(m_text)
        scene.collection.objects.link(label)
    lo[1] -= 0.12 * size
    center = (lo + hi) / 2
    bpy.ops.mesh.primitive_plane_add(size=200 * (hi - lo).max(), location=(center[0], center[1], floor_z))
    floor = bpy.context.object
    floor.name = "Floor"
    floor.data.materials.append(material("Floor", (0.8, 0.8, 0.8), roughness=0.9))

    cam_data = bpy.data.cameras.new("Camera")
    cam_data.lens = 50
    cam = bpy.data.objects.new("Camera", cam_data)
    scene.collection.objects.link(cam)
    width, height = hi[0] - lo[0], hi[2] - lo[2]
    aspect = scene.render.resolution_x / scene.render.resolution_y
    fov = 2 * math.atan(cam_data.sensor_width / (2 * cam_data.lens))  # horizontal
    dist = 1.3 * max(width, height * aspect) / (2 * math.tan(fov / 2)) + (hi[1] - lo[1]) / 2
    elev = math.radians(12)
    cam.location = Vector((center[0], center[1] - dist * math.cos(elev), center[2] + dist * math.sin(elev)))
    direction = Vector(center) - cam.location
    cam.rotation_euler = direction.to_track_quat('-Z', 'Y').to_euler()
    scene.camera = cam

    for name, energy, loc in (("Key", 120, (-1.0, -1.2, 1.3)), ("Fill", 40, (1.3, -0.8, 0.6)),
                              ("Rim", 80, (0.3, 1.5, 1.2))):
        light = bpy.data.lights.new(name, 'AREA')
        light.size = 0.5 * size
        light.energy = energy * size * size
        lobj = bpy.data.objects.new(name, light)
        lobj.location = Vector(center) + size * Vector(loc)
        lobj.rotation_euler = (Vector(center) - lobj.location).to_track_quat('-Z', 'Y').to_euler()
        scene.collection.objects.link(lobj)

    world = bpy.data.worlds.new("World")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.9, 0.92, 0.95, 1.0)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.25
    scene.world = world


def setup_render(scene, samples, resolution):
    scene.render.engine = 'CYCLES'
    scene.cycles.device = 'CPU'
    scene.cycles.samples = samples
    scene.cycles.use_adaptive_sampling = True
    scene.cycles.max_bounces = 4
    try:
        import _cycles
        oidn = bool(getattr(_cycles, "with_openimagedenoise", False))
    except ImportError:
        oidn = False
    scene.cycles.use_denoising = oidn
    if oidn:
        scene.cycles.denoiser = 'OPENIMAGEDENOISE'
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = 'PNG'
    scene.render.image_settings.color_mode = 'RGB'
    scene.view_settings.view_transform = 'AgX' if 'AgX' in [
        t.identifier for t in scene.view_settings.bl_rna.properties['view_transform'].enum_items] else 'Filmic'
    return oidn


def solve_into(obj, mode, key_name):
    """Solve ``obj`` in ``mode`` from its rest shape into shape key ``key_name``; its vertices."""
    settings = obj.plastic_deform
    settings.mode, settings.key_name, settings.warm_start = mode, key_name, False
    select_only(obj)
    t = time.perf_counter()
    status = bpy.ops.plastic_deform.solve('EXEC_DEFAULT')
    keys = obj.data.shape_keys
    if status != {'FINISHED'} or keys is None or keys.key_blocks.get(key_name) is None:
        raise SystemExit(f"demo: the {mode} solve failed (see the message above)")
    key = keys.key_blocks[key_name]
    solved = np.empty(len(key.data) * 3, np.float32)
    key.data.foreach_get("co", solved)
    print(f"{mode}: solved in {time.perf_counter() - t:.1f} s into shape key '{key_name}'", flush=True)
    return solved.reshape(-1, 3).astype(np.float64)


def copy_showing(obj, name, key_name, offset):
    """A copy of ``obj`` with its own mesh, showing only shape key ``key_name`` (None: the rest)."""
    scene = bpy.context.scene
    copy = obj.copy()
    copy.data = obj.data.copy()
    copy.name = name
    scene.collection.objects.link(copy)
    for key in copy.data.shape_keys.key_blocks[1:]:
        key.value = 1.0 if key.name == key_name else 0.0
    if key_name is None:
        copy.data.attributes.remove(copy.data.attributes["Plastic Stretch"])
    copy.location = copy.location + offset
    return copy


def main():
    args = parse_args()
    t0 = time.perf_counter()
    os.makedirs(args.out, exist_ok=True)
    plastic_deform = import_addon()
    if not hasattr(bpy.types, "PLASTIC_DEFORM_OT_solve"):
        plastic_deform.register()
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene

    from plastic_deform.solver.mesh import read_mesh
    verts, polygons = read_mesh(MESH)
    faces = [p.tolist() for p in polygons]
    with open(LANDMARKS, encoding="utf-8") as f:
        spec = json.load(f)
    anchor = spec["fixed"][0]
    pulls = {lm["vertex"]: np.array(lm["target"], np.float64) for lm in spec["landmarks"]}
    if not args.single_ear:
        pulls[SECOND_EAR] = verts[anchor] + SCALE * (verts[SECOND_EAR] - verts[anchor])

    # The bunny is y-up and ~0.15 units tall: stand it up in Blender's z-up world at 10x. The
    # solver works in the object's own space; the Empties are mapped through its inverse matrix.
    obj = new_object("Bunny", verts, faces)
    obj.rotation_euler = (math.radians(90), 0, 0)
    obj.scale = (10, 10, 10)
    bpy.context.view_layer.update()
    print(f"Plastic Deform demo: {MESH}: {len(verts)} vertices, {len(faces)} faces", flush=True)

    empties = add_landmarks(obj, [anchor, *pulls])
    empties[anchor].plastic_landmark.anchor = True
    mw = np.array(obj.matrix_world)
    for v, target in pulls.items():
        empties[v].location = Vector(mw[:3, :3] @ target + mw[:3, 3])
    if args.max_iters:
        obj.plastic_deform.max_iters = args.max_iters
    print(f"landmarks: {sorted(pulls)} -> targets, anchor: {anchor}", flush=True)

    # Grow first (the stretch attribute of a copy of the mesh keeps its colors), then Edit on
    # the object itself, from the rest shape each time.
    grown = world_points(obj, solve_into(obj, spec.get("settings", {}).get("mode", "grow"),
                                         "Plastic Deform"))
    width = grown[:, 0].max() - grown[:, 0].min()
    step = Vector((1.2 * width, 0, 0))
    grow = copy_showing(obj, "Bunny Grow", "Plastic Deform", step)
    edited = world_points(obj, solve_into(obj, "edit", "Plastic Edit"))
    obj.data.shape_keys.key_blocks["Plastic Deform"].value = 0.0
    before = copy_showing(obj, "Bunny Before", None, -step)
    rest = world_points(obj, verts)
    target_obj = np.array(list(pulls.values()))
    reached = {v: float(np.linalg.norm(edited[v] - world_points(obj, t[None])[0]))
               for v, t in pulls.items()}
    print("edit: landmark distance to target (world units): "
          + ", ".join(f"v{v} {d:.2e}" for v, d in reached.items()), flush=True)

    rest_world = world_points(obj, np.array([verts[v] for v in pulls]))
    target_world = world_points(obj, target_obj)
    anchor_world = world_points(obj, verts[anchor][None])[0]
    bpy.context.view_layer.update()
    dress([(before, "Before", -step, rest - np.array(step), False),
           (obj, "Edit mode", Vector(), edited, True),
           (grow, "Grow mode", step, grown + np.array(step), True)],
          rest_world, target_world, anchor_world,
          radius=0.016 * float(np.linalg.norm(grown.max(0) - grown.min(0))))
    oidn = setup_render(scene, args.samples, args.resolution)
    select_only(obj)

    blend = os.path.join(args.out, "demo.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend, check_existing=False)
    print(f"saved {blend}", flush=True)
    if not args.no_render:
        t_render = time.perf_counter()
        png = os.path.join(args.out, "demo.png")
        scene.render.filepath = png
        bpy.ops.render.render(write_still=True)
        print(f"rendered {png} ({args.resolution[0]}x{args.resolution[1]}, {args.samples} samples, "
              f"denoise {'on' if oidn else 'off'}) in {time.perf_counter() - t_render:.1f} s", flush=True)
    print(f"demo done in {time.perf_counter() - t0:.1f} s", flush=True)


if __name__ == "__main__":
    code = 0
    try:
        main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
        if not isinstance(exc.code, int):
            print(exc.code, file=sys.stderr)
    except Exception:
        import traceback
        traceback.print_exc()
        code = 1
    if not bpy.app.binary_path or bpy.app.background:
        # The bpy 4.2 module segfaults in its exit destructors once an add-on registered
        # callbacks (see tests/blender/conftest.py); leave with our own status.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
