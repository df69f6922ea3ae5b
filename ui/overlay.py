"""Viewport overlay: where an edit with a Falloff may change the shape.

Like Proportional Editing's circle: around each pulled landmark's rest vertex (or surface point)
of the panel's mesh, three great circles of the falloff radius (the solver's rule: straight-line
distance, a fraction of the Basis bounding-box diagonal, measured in the object's space). Drawing
only.
"""

import bpy
import numpy as np

from ..operators import data
from ..solver.locality import pulled_landmarks

SEGMENTS = 48
COLOR = (1.0, 0.55, 0.1, 0.8)

_handles = []  # the SpaceView3D draw handler while the add-on is registered


def rings(centers, radius, segments=SEGMENTS):
    """Line-list vertices (k·3·segments·2, 3): three great circles of ``radius`` (in the planes
    xy, yz and zx) about each of ``centers`` (k, 3)."""
    t = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    c, s, z = np.cos(t), np.sin(t), np.zeros_like(t)
    circles = np.stack([np.stack(p, axis=1) for p in ((c, s, z), (z, c, s), (s, z, c))])
    lines = np.stack([circles, np.roll(circles, -1, axis=1)], axis=2).reshape(-1, 3)
    return (np.asarray(centers, float)[:, None, :] + radius * lines[None]).reshape(-1, 3)


def falloff_lines(obj):
    """World-space line vertices (q, 3) of ``obj``'s falloff region, or None when there is none
    to draw (falloff 0, Edit Mode, no landmarks, a degenerate transform)."""
    falloff = obj.plastic_deform.falloff / 100.0
    if falloff <= 0.0 or obj.data.is_editmode:
        return None
    verts = data.base_coords(obj.data)
    empties = [e for e in data.landmark_empties(obj) if not e.plastic_landmark.anchor]
    # Loop triangles only for face landmarks: this runs on every redraw of the viewport.
    tris = data.triangles(obj.data)[0] if any(e.plastic_landmark.face >= 0 for e in empties) else None
    rest, valid = data.rest_points(verts, tris, empties)
    empties, rest = [e for e, ok in zip(empties, valid) if ok], rest[valid]
    m = data.matrix(obj)
    if not empties or abs(np.linalg.det(m[:3, :3])) < 1e-12:
        return None
    targets = data.to_object(obj, np.array([e.matrix_world.translation for e in empties]))
    diag = float(np.linalg.norm(np.ptp(verts, axis=0))) or 1.0
    pulled = pulled_landmarks(rest / diag, targets / diag)
    local = rings(rest[pulled], falloff * diag)
    return local @ m[:3, :3].T + m[:3, 3]


def draw():
    obj = data.mesh_for(bpy.context)
    lines = falloff_lines(obj) if obj is not None else None
    if lines is None:
        return
    import gpu  # only where a viewport draws (not in background mode)
    from gpu_extras.batch import batch_for_shader

    shader = gpu.shader.from_builtin('UNIFORM_COLOR')
    batch = batch_for_shader(shader, 'LINES', {"pos": lines.astype(np.float32)})
    gpu.state.blend_set('ALPHA')
    shader.uniform_float("color", COLOR)
    batch.draw(shader)
    gpu.state.blend_set('NONE')


def register():
    _handles.append(bpy.types.SpaceView3D.draw_handler_add(draw, (), 'WINDOW', 'POST_VIEW'))


def unregister():
    while _handles:
        bpy.types.SpaceView3D.draw_handler_remove(_handles.pop(), 'WINDOW')
