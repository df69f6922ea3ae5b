"""Symmetric edits in Blender: mirrored landmark partners, partners that follow each other, a
mirror-symmetric result, and a clear message where the mesh is not symmetric."""

import bpy
import numpy as np
import pytest

from plastic_deform.operators import data
from plastic_deform.solver.symmetry import mirror_partners

import bl_util as u

FAST = dict(max_iters=8, backend='python')


def _sheet(symmetric=True):
    """A quad grid on [-1, 1]² (symmetric about x = 0 and y = 0), its border held, mesh X
    Symmetry on; and a vertex off the plane to pull."""
    obj = u.make_grid(cuts=12)
    obj.data.use_mirror_x = True
    for name, value in FAST.items():
        setattr(obj.plastic_deform, name, value)
    verts = data.base_coords(obj.data)
    if not symmetric:
        obj.data.vertices[int(np.argmin(verts[:, 0] + verts[:, 1]))].co.x += 0.05
        verts = data.base_coords(obj.data)
    border = np.flatnonzero(np.abs(verts[:, :2]).max(axis=1) > 0.99)
    obj.vertex_groups.new(name="Border").add([int(v) for v in border], 1.0, 'REPLACE')
    obj.plastic_deform.anchor_group = "Border"
    inner = int(np.argmin(np.linalg.norm(verts[:, :2] - [0.4, 0.2], axis=1)))
    return obj, verts, inner


def test_add_landmarks_adds_mirror_partners():
    obj, verts, v = _sheet()
    (e,) = u.add_landmarks(obj, [v])
    empties = data.landmark_empties(obj)
    assert len(empties) == 2
    mate = e.plastic_landmark.mirror
    assert mate is not None and mate.plastic_landmark.mirror == e
    assert mate.plastic_landmark.vertex == mirror_partners(verts, "x")[v]
    np.testing.assert_allclose(np.array(mate.matrix_world.translation)[0], -verts[v, 0], atol=1e-6)


def test_no_partners_without_symmetry():
    obj, _verts, v = _sheet()
    obj.data.use_mirror_x = False
    (e,) = u.add_landmarks(obj, [v])
    assert len(data.landmark_empties(obj)) == 1 and e.plastic_landmark.mirror is None
    obj.plastic_deform.symmetry = 'X'                  # the panel's own setting wins over the mesh's
    assert obj.plastic_deform.symmetry_axis() == "x"


def test_moving_one_moves_its_partner_mirrored():
    obj, _verts, v = _sheet()
    obj.location = (3.0, 1.0, 0.5)                     # the plane is the mesh's, not the world's
    bpy.context.view_layer.update()
    (e,) = u.add_landmarks(obj, [v])
    mate = e.plastic_landmark.mirror
    e.location += type(e.location)((0.1, -0.05, 0.3))
    bpy.context.view_layer.update()                    # depsgraph_update_post moves the partner
    a, b = np.array(e.matrix_world.translation), np.array(mate.matrix_world.translation)
    np.testing.assert_allclose([a[0] - 3.0, a[1], a[2]], [3.0 - b[0], b[1], b[2]], atol=1e-6)
    mate.location.z -= 0.1                              # and the other way round
    bpy.context.view_layer.update()
    assert abs(e.matrix_world.translation.z - mate.matrix_world.translation.z) < 1e-6


def test_symmetric_solve_gives_a_mirror_symmetric_key():
    obj, verts, v = _sheet()
    (e,) = u.add_landmarks(obj, [v])
    e.location.z += 0.3
    e.location.x += 0.1
    bpy.context.view_layer.update()
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.plastic_deform.solve('EXEC_DEFAULT') == {'FINISHED'}
    key = data.key_coords(obj.data.shape_keys.key_blocks["Plastic Deform"])
    partner = mirror_partners(verts, "x")
    mirror = key[partner] * [-1.0, 1.0, 1.0]
    assert np.abs(key - mirror).max() <= 1e-6 * np.linalg.norm(np.ptp(verts, axis=0))
    assert key[v, 2] > 0.2                              # the pull was made


def test_a_vertex_without_partner_gets_no_mirror_landmark(capsys):
    obj, verts, _v = _sheet(symmetric=False)
    moved = int(np.argmin(verts[:, 0] + verts[:, 1]))        # the vertex _sheet moved off its place
    u.add_landmarks(obj, [moved])
    assert len(data.landmark_empties(obj)) == 1
    assert data.landmark_empties(obj)[0].plastic_landmark.mirror is None
    assert "1 selected vertices have no mirror partner about X" in capsys.readouterr().out


def test_asymmetric_mesh_gets_a_clear_message():
    obj, _verts, v = _sheet(symmetric=False)
    (e,) = u.add_landmarks(obj, [v])
    e.location.z += 0.3
    bpy.context.view_layer.update()
    bpy.context.view_layer.objects.active = obj
    with pytest.raises(RuntimeError, match=r"not mirror-symmetric about x: 2 vertices .*selected"):
        bpy.ops.plastic_deform.solve('EXEC_DEFAULT')
    assert obj.data.shape_keys is None and data.STATE not in obj.data


def test_face_landmark_in_a_symmetric_solve():
    """A landmark on a quad of one side gets its partner on the mirror quad; the solve splits the
    quads mirror-consistently and finds both bound points on their new triangles; the result is
    symmetric and both points moved."""
    import bmesh

    obj, verts, _v = _sheet()
    tris, polys = data.triangles(obj.data)
    centres = np.array([verts[list(p.vertices)].mean(axis=0) for p in obj.data.polygons])
    quad = int(np.argmin(np.linalg.norm(centres[:, :2] - [0.45, 0.25], axis=1)))
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')
    bpy.context.tool_settings.mesh_select_mode = (False, False, True)
    bm = bmesh.from_edit_mesh(obj.data)
    for f in bm.faces:
        f.select_set(f.index == quad)
    bmesh.update_edit_mesh(obj.data)
    assert bpy.ops.plastic_deform.add_landmarks() == {'FINISHED'}
    bpy.ops.object.mode_set(mode='OBJECT')
    e, mate = data.landmark_empties(obj)
    assert e.plastic_landmark.mirror == mate and mate.plastic_landmark.mirror == e
    if int(polys[e.plastic_landmark.face]) != quad:
        e, mate = mate, e
    np.testing.assert_allclose(np.array(mate.matrix_world.translation),
                               np.array(e.matrix_world.translation) * [-1.0, 1.0, 1.0], atol=1e-6)
    e.location.z += 0.3
    bpy.context.view_layer.update()                     # the partner follows
    assert abs(mate.location.z - 0.3) < 1e-6
    assert bpy.ops.plastic_deform.solve('EXEC_DEFAULT') == {'FINISHED'}
    key = data.key_coords(obj.data.shape_keys.key_blocks["Plastic Deform"])
    partner = mirror_partners(verts, "x")
    assert np.abs(key - key[partner] * [-1.0, 1.0, 1.0]).max() <= 1e-6 * np.linalg.norm(np.ptp(verts, axis=0))
    lm = e.plastic_landmark
    reached = np.array(lm.barycentric) @ key[list(lm.corners)]
    assert abs(reached[2] - 0.3) < 0.02                                 # the bound point was pulled
    mirrored = np.array(lm.barycentric) @ key[partner[list(lm.corners)]]
    assert abs(mirrored[2] - 0.3) < 0.02                                 # ... and its mirror image
