"""Landmarks on the surface: Add Landmark at Cursor, Add Landmarks on a face selection, solving,
save/reload, topology changes, Reset and Rebind of face-bound Empties."""

import bmesh
import bpy
import numpy as np
import pytest
from mathutils import Vector

from plastic_deform.operators import data

import bl_util as u


def _world(obj, points):
    m = np.array(obj.matrix_world)
    return np.asarray(points) @ m[:3, :3].T + m[:3, 3]


def _bound_point(obj, lm, coords=None):
    """The point (object space) an Empty is bound to, on ``coords`` (default: the Basis)."""
    coords = data.base_coords(obj.data) if coords is None else coords
    tris, _ = data.triangles(obj.data)
    assert tuple(tris[lm.face]) == tuple(lm.corners)
    return np.array(lm.barycentric) @ coords[tris[lm.face]]


def _add_at_cursor(obj, world_point, anchor=False):
    bpy.context.scene.cursor.location = Vector(world_point)
    bpy.context.view_layer.objects.active = obj
    before = set(data.landmark_empties(obj))
    assert bpy.ops.plastic_deform.add_landmark_at_cursor(anchor=anchor) == {'FINISHED'}
    (empty,) = set(data.landmark_empties(obj)) - before
    return empty


def _transformed_sphere():
    obj = u.make_sphere(location=(1, 2, 3), rotation=(0.3, 0.2, 0.1))
    obj.scale = (1, 2, 0.5)
    bpy.context.view_layer.update()
    return obj


def test_add_landmark_at_cursor_binds_the_face_and_barycentric_of_the_cursor():
    obj = _transformed_sphere()
    verts = data.base_coords(obj.data)
    tris, _ = data.triangles(obj.data)
    t, w = 37, np.array([0.2, 0.3, 0.5])
    a, b, c = verts[tris[t]]
    point = w @ verts[tris[t]]
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal)
    # near the surface, not on it: a hair off along the face normal (object space)
    empty = _add_at_cursor(obj, _world(obj, point + 1e-3 * normal))
    lm = empty.plastic_landmark
    assert lm.target == obj and lm.face == t and lm.vertex == -1
    assert tuple(lm.corners) == tuple(tris[t])
    np.testing.assert_allclose(lm.barycentric, w, atol=1e-5)
    np.testing.assert_allclose(_bound_point(obj, lm), point, atol=1e-5)
    np.testing.assert_allclose(lm.rest, point, atol=1e-5)
    np.testing.assert_allclose(empty.matrix_world.translation, _world(obj, point), atol=1e-5)
    assert lm.topology == data.topology(obj.data)
    assert empty.users_collection[0] == obj.plastic_deform.collection
    # gather hands the solver the surface point
    empty.location = Vector(empty.location) + Vector((0, 0, 0.2))
    u.add_landmarks(obj, [0], anchor=True)
    problem = data.gather(obj)
    (face, bary), = problem.landmarks
    assert face == t and np.allclose(bary, w, atol=1e-5) and problem.empties == [empty.name]


def test_add_landmarks_on_a_face_selection_binds_each_face_centre():
    obj = u.make_grid(cuts=6)                       # quads
    bpy.ops.mesh.primitive_circle_add(vertices=12, fill_type='NGON', location=(0, 0, 2))
    disc = bpy.context.object                       # one 12-gon: many loop triangles
    for target, faces in ((obj, [3, 10]), (disc, [0])):
        bpy.context.view_layer.objects.active = target
        bpy.ops.object.mode_set(mode='EDIT')
        bpy.context.tool_settings.mesh_select_mode = (False, False, True)
        bm = bmesh.from_edit_mesh(target.data)
        bm.faces.ensure_lookup_table()
        for f in bm.faces:
            f.select_set(f.index in faces)
        bmesh.update_edit_mesh(target.data)
        assert bpy.ops.plastic_deform.add_landmarks() == {'FINISHED'}
        bpy.ops.object.mode_set(mode='OBJECT')
        verts = data.base_coords(target.data)
        tris, polys = data.triangles(target.data)
        empties = data.landmark_empties(target)
        assert sorted(int(polys[e.plastic_landmark.face]) for e in empties) == faces
        for e in empties:
            lm = e.plastic_landmark
            p = int(polys[lm.face])
            centre = verts[list(target.data.polygons[p].vertices)].mean(axis=0)
            np.testing.assert_allclose(_bound_point(target, lm), centre, atol=1e-5)
            assert min(lm.barycentric) >= 0 and sum(lm.barycentric) == pytest.approx(1, abs=1e-6)
            np.testing.assert_allclose(e.matrix_world.translation, _world(target, centre), atol=1e-5)
    assert len(disc.data.loop_triangles) == 10
    # nothing selected: a clear error, nothing added
    bpy.ops.object.mode_set(mode='EDIT')
    bpy.ops.mesh.select_all(action='DESELECT')
    with pytest.raises(RuntimeError, match="Select the faces"):
        bpy.ops.plastic_deform.add_landmarks()
    bpy.ops.object.mode_set(mode='OBJECT')
    assert len(data.landmark_empties(disc)) == 1


def test_solve_with_a_surface_landmark_writes_the_key_and_reaches_it():
    obj = u.make_sphere()
    obj.plastic_deform.max_iters = 12
    verts = data.base_coords(obj.data)
    tris, _ = data.triangles(obj.data)
    top = int(np.argmax(verts[tris].mean(axis=1)[:, 2]))           # a face at the top
    point = np.array([0.2, 0.3, 0.5]) @ verts[tris[top]]
    empty = _add_at_cursor(obj, point)
    u.add_landmarks(obj, [int(np.argmin(verts[:, 2]))], anchor=True)
    target = point + [0.0, 0.0, 0.3]
    empty.location = Vector(target)
    bpy.context.view_layer.update()
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.plastic_deform.solve('EXEC_DEFAULT') == {'FINISHED'}
    keys = obj.data.shape_keys.key_blocks
    assert [k.name for k in keys] == ["Basis", "Plastic Deform"]
    assert np.array_equal(data.base_coords(obj.data), verts)           # Basis untouched
    reached = _bound_point(obj, empty.plastic_landmark, data.key_coords(keys["Plastic Deform"]))
    diag = np.linalg.norm(np.ptp(verts, axis=0))
    assert np.linalg.norm(reached - target) < 0.02 * diag
    assert np.linalg.norm(reached - point) > 0.2                        # it did move


def test_surface_binding_survives_save_reload(tmp_path):
    obj = _transformed_sphere()
    verts = data.base_coords(obj.data)
    tris, _ = data.triangles(obj.data)
    empty = _add_at_cursor(obj, _world(obj, np.array([0.6, 0.3, 0.1]) @ verts[tris[12]]))
    empty.plastic_landmark.weight = 2.5
    saved = {k: tuple(getattr(empty.plastic_landmark, k)) for k in ("corners", "barycentric", "rest")}
    name = empty.name
    path = str(tmp_path / "surface.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj, empty = bpy.data.objects["Ball"], bpy.data.objects[name]
    lm = empty.plastic_landmark
    assert lm.target == obj and lm.face == 12 and lm.vertex == -1 and lm.weight == 2.5
    assert {k: tuple(getattr(lm, k)) for k in saved} == saved
    assert lm.topology == data.topology(obj.data)
    u.add_landmarks(obj, [0], anchor=True)
    (face, bary), = data.gather(obj).landmarks
    assert face == 12 and np.allclose(bary, [0.6, 0.3, 0.1], atol=1e-6)


def test_edited_topology_is_detected_and_rebind_finds_the_surface_point():
    obj = u.make_sphere()
    verts = data.base_coords(obj.data)
    tris, _ = data.triangles(obj.data)
    point = np.array([1 / 3, 1 / 3, 1 / 3]) @ verts[tris[50]]
    empty = _add_at_cursor(obj, point)
    u.add_landmarks(obj, [0], anchor=True)
    u.select_vertices(obj, [int(v) for v in tris[200]])               # far from face 50
    bpy.ops.mesh.delete(type='VERT')
    bpy.ops.object.mode_set(mode='OBJECT')
    with pytest.raises(data.PlasticError, match=f"'{empty.name}' was bound"):
        data.gather(obj)
    assert bpy.ops.plastic_deform.rebind_landmarks() == {'FINISHED'}
    lm = empty.plastic_landmark
    np.testing.assert_allclose(_bound_point(obj, lm), point, atol=1e-5)
    assert lm.topology == data.topology(obj.data)
    assert len(data.gather(obj).landmarks) == 1


def test_reset_puts_the_empty_back_on_its_surface_point_and_a_lock_holds_it():
    obj = _transformed_sphere()
    verts = data.base_coords(obj.data)
    tris, _ = data.triangles(obj.data)
    point = np.array([0.1, 0.1, 0.8]) @ verts[tris[7]]
    empty = _add_at_cursor(obj, _world(obj, point))
    empty.location = (5, 5, 5)
    assert bpy.ops.plastic_deform.reset_landmarks(name=empty.name) == {'FINISHED'}
    np.testing.assert_allclose(empty.matrix_world.translation, _world(obj, point), atol=1e-5)
    # locked, a face Empty is a surface anchor, wherever the Empty is
    empty.location = (5, 5, 5)
    empty.plastic_landmark.anchor = True
    u.add_landmarks(obj, [3])
    problem = data.gather(obj)
    assert problem.empties == [data.landmark_empties(obj)[-1].name] and problem.landmarks == [3]
    (face, bary), = problem.fixed
    assert face == 7 and np.allclose(bary, [0.1, 0.1, 0.8], atol=1e-5)


def test_a_locked_face_empty_holds_its_point_exactly_in_the_solve():
    obj = u.make_sphere()
    obj.plastic_deform.max_iters = 12
    verts = data.base_coords(obj.data)
    tris, _ = data.triangles(obj.data)
    centres = verts[tris].mean(axis=1)
    held = [int(np.argmax(centres @ d)) for d in ([0, 0, -1], [-0.5, 0.9, -0.3], [0.5, 0, 0.85])]
    w = np.array([1 / 3, 1 / 3, 1 / 3])
    for f in held:
        _add_at_cursor(obj, w @ verts[tris[f]], anchor=True).location = (4, 4, 4)   # Empty moved: no matter
    top = int(np.argmax(verts[:, 2]))
    (pull,) = u.add_landmarks(obj, [top])
    pull.location.z += 0.3
    problem = data.gather(obj)
    assert sorted(f for f, _ in problem.fixed) == sorted(held)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.plastic_deform.solve('EXEC_DEFAULT') == {'FINISHED'}
    key = data.key_coords(obj.data.shape_keys.key_blocks["Plastic Deform"])
    diag = np.linalg.norm(np.ptp(verts, axis=0))
    for f in held:                 # held to the key's float32 precision, its corners moved
        assert np.linalg.norm(w @ key[tris[f]] - w @ verts[tris[f]]) <= 1e-6 * diag
    assert np.abs(key[tris[held]] - verts[tris[held]]).max() > 1e-3 * diag
    assert key[top, 2] - verts[top, 2] > 0.2


def test_add_landmark_at_cursor_in_edit_mode_binds_on_the_edited_mesh_and_keeps_the_edits():
    obj = u.make_sphere()
    bpy.ops.object.mode_set(mode='EDIT')
    bm = bmesh.from_edit_mesh(obj.data)
    bm.verts.ensure_lookup_table()
    top = max(bm.verts, key=lambda v: v.co.z)
    top.co.z += 0.5                                          # an edit not yet in the mesh data
    bmesh.ops.delete(bm, geom=[min(bm.verts, key=lambda v: v.co.z)], context='VERTS')   # topology
    bmesh.update_edit_mesh(obj.data)
    face = next(f for f in bm.faces if top in f.verts)
    point = np.mean([v.co for v in face.verts], axis=0)      # on the edited surface
    edited = np.array([v.co for v in bm.verts])
    empty = _add_at_cursor(obj, point)
    assert obj.mode == 'EDIT'
    bpy.ops.object.mode_set(mode='OBJECT')
    np.testing.assert_allclose(data.base_coords(obj.data), edited, atol=1e-6)   # edits kept
    lm = empty.plastic_landmark
    assert lm.topology == data.topology(obj.data)
    np.testing.assert_allclose(_bound_point(obj, lm), point, atol=1e-5)
    np.testing.assert_allclose(empty.matrix_world.translation, point, atol=1e-5)
    (face, _), = data.gather(obj).landmarks                  # valid for the solve
    assert face == lm.face
