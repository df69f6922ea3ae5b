"""Scene helpers for the Blender tests (imported by the test modules)."""

import time
from pathlib import Path

import bmesh
import bpy
import numpy as np
from mathutils import Vector

from plastic_deform.operators import data

REPO = Path(__file__).resolve().parents[2]

def make_sphere(subdivisions=3, name="Ball", **kw):
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=subdivisions, radius=1.0, **kw)
    obj = bpy.context.object
    obj.name = name
    return obj

def make_grid(cuts=10, name="Sheet", **kw):
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=cuts, y_subdivisions=cuts, size=2.0, **kw)
    obj = bpy.context.object
    obj.name = name
    return obj

def select_vertices(obj, indices):
    """Edit Mode with exactly ``indices`` selected (stays in Edit Mode)."""
    bpy.context.view_layer.objects.active = obj
    if obj.mode != 'EDIT':
        bpy.ops.object.mode_set(mode='EDIT')
    bm = bmesh.from_edit_mesh(obj.data)
    wanted = set(indices)
    for seq in (bm.faces, bm.edges):
        for elem in seq:
            elem.select = False
    for v in bm.verts:
        v.select = v.index in wanted
    bmesh.update_edit_mesh(obj.data)

def add_landmarks(obj, indices, anchor=False):
    """Add Landmarks from an Edit Mode selection; back in Object Mode. Returns Empties in
    the order of ``indices``."""
    select_vertices(obj, indices)
    assert bpy.ops.plastic_deform.add_landmarks(anchor=anchor) == {'FINISHED'}
    bpy.ops.object.mode_set(mode='OBJECT')
    by_vertex = {e.plastic_landmark.vertex: e for e in data.landmark_empties(obj)}
    return [by_vertex[i] for i in indices]

def world_key_coords(obj, key):
    co = np.empty(len(obj.data.vertices) * 3, np.float32)
    obj.data.shape_keys.key_blocks[key].data.foreach_get("co", co)
    m = np.array(obj.matrix_world)
    return co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]

def pole_setup(obj, pull=0.3):
    """A sphere pulled out at its top vertex, held at its bottom: returns (top, bottom, target)."""
    verts = data.base_coords(obj.data)
    top, bottom = int(np.argmax(verts[:, 2])), int(np.argmin(verts[:, 2]))
    lm_top, lm_bottom = add_landmarks(obj, [top, bottom])
    lm_bottom.plastic_landmark.anchor = True
    target = np.array(lm_top.matrix_world.translation) + np.array(
        obj.matrix_world.to_3x3() @ Vector((0, 0, pull)))
    lm_top.location = target  # landmark Empties are unparented
    bpy.context.view_layer.update()
    return top, bottom, target


def finish(task, timeout=120.0):
    """Pump a background task (``jobs.Job``, ``bake.Bake``) on this thread until it is done."""
    end = time.perf_counter() + timeout
    while not task.pump():
        assert time.perf_counter() < end, "did not finish"
        time.sleep(0.005)
    return task
