"""Generate data/meshes/suzanne.obj: Blender's Monkey primitive with one level of Catmull-Clark
subdivision applied, triangulated (2012 vertices, 3936 triangles; the head and two loose eyes).

    .venv/bin/python tools/make_suzanne.py [--out data/meshes/suzanne.obj]

Needs the bpy module (the .venv of ``make demo``). The mesh is committed so that the bench and
the solver tests need no Blender; rerun this only to rebuild it.
"""

import argparse
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(os.path.dirname(HERE), "data", "meshes", "suzanne.obj")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=OUT)
    args = parser.parse_args(argv)
    import bpy
    import bmesh  # after bpy: it is a module of Blender's

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.mesh.primitive_monkey_add()
    obj = bpy.context.object
    obj.modifiers.new("Subdivision", "SUBSURF").levels = 1
    bpy.ops.object.modifier_apply(modifier="Subdivision")
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bmesh.ops.triangulate(bm, faces=bm.faces[:])
    bm.to_mesh(obj.data)
    bm.free()
    mesh = obj.data
    with open(args.out, "w", encoding="utf-8") as f:
        f.write("# Blender's Suzanne (Add > Mesh > Monkey), Subdivision level 1 applied, "
                "triangulated; tools/make_suzanne.py\n")
        for v in mesh.vertices:
            f.write("v {:.7g} {:.7g} {:.7g}\n".format(*v.co))
        for p in mesh.polygons:
            f.write("f {} {} {}\n".format(*(i + 1 for i in p.vertices)))
    print(f"wrote {args.out}: {len(mesh.vertices)} vertices, {len(mesh.polygons)} triangles")
    sys.stdout.flush()
    os._exit(0)  # the bpy 4.2 module can crash in its exit destructors


if __name__ == "__main__":
    main()
