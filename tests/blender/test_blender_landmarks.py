"""Registration, Add Landmarks from an Edit Mode selection, bindings that survive save/rename."""

import bpy
import numpy as np
import pytest

import plastic_deform
from plastic_deform.operators import data, handlers, props
from plastic_deform.solver import Settings

import bl_util as u


def test_register_unregister_twice():
    for _ in range(2):
        plastic_deform.unregister()
        assert not hasattr(bpy.types.Object, "plastic_deform")
        assert not hasattr(bpy.types, "PLASTIC_DEFORM_OT_solve")
        assert not hasattr(bpy.types, "PLASTIC_DEFORM_PT_main")
        assert not any(fn in getattr(bpy.app.handlers, name) for name, fn in handlers.HANDLERS)
        plastic_deform.register()
        assert hasattr(bpy.types, "PLASTIC_DEFORM_OT_solve") and hasattr(bpy.types, "PLASTIC_DEFORM_UL_landmarks")
        assert all(getattr(bpy.app.handlers, name)[:].count(fn) == 1 for name, fn in handlers.HANDLERS)
    assert bpy.ops.plastic_deform.add_landmarks.poll() is False  # not in Edit Mode


def test_settings_default_to_solver():
    obj = u.make_sphere()
    defaults = Settings()
    for name in props.SOLVER_FIELDS:
        value = getattr(obj.plastic_deform, name)
        assert value == pytest.approx(getattr(defaults, name), rel=1e-6), name
    assert obj.plastic_deform.solver_settings() == defaults


def test_add_landmarks_from_edit_selection():
    obj = u.make_sphere(location=(1, 2, 3), rotation=(0.3, 0.2, 0.1))
    obj.scale = (1, 2, 0.5)
    bpy.context.view_layer.update()
    empties = u.add_landmarks(obj, [0, 5, 7])
    verts = data.base_coords(obj.data)
    m = np.array(obj.matrix_world)
    for e, i in zip(empties, [0, 5, 7]):
        lm = e.plastic_landmark
        assert lm.target == obj and lm.vertex == i and not lm.anchor and lm.weight == 1.0
        assert np.allclose(lm.rest, verts[i], atol=1e-6)
        assert np.allclose(e.matrix_world.translation, m[:3, :3] @ verts[i] + m[:3, 3], atol=1e-5)
        assert e.empty_display_type == 'SPHERE'
        assert 0 < e.empty_display_size < obj.dimensions.length
        assert e.users_collection[0] == obj.plastic_deform.collection
    assert obj.plastic_deform.collection.name == "Ball Landmarks"
    # a vertex gets one landmark only
    u.select_vertices(obj, [5, 9])
    bpy.ops.plastic_deform.add_landmarks(anchor=True)
    bpy.ops.object.mode_set(mode='OBJECT')
    lms = {e.plastic_landmark.vertex: e.plastic_landmark.anchor for e in data.landmark_empties(obj)}
    assert lms == {0: False, 5: False, 7: False, 9: True}


def test_add_landmarks_needs_selection():
    obj = u.make_sphere()
    u.select_vertices(obj, [])
    with pytest.raises(RuntimeError, match="Select the vertices"):
        bpy.ops.plastic_deform.add_landmarks()
    assert not data.landmark_empties(obj)


def test_rest_position_is_basis_when_another_key_is_active():
    obj = u.make_sphere()
    obj.shape_key_add(name="Basis", from_mix=False)
    key = obj.shape_key_add(name="Moved", from_mix=False)
    key.data[3].co.z += 0.5
    obj.active_shape_key_index = 1
    (e,) = u.add_landmarks(obj, [3])
    basis = data.base_coords(obj.data)
    assert np.allclose(e.plastic_landmark.rest, basis[3], atol=1e-6)
    assert e.matrix_world.translation.z == pytest.approx(basis[3, 2] + 0.5, abs=1e-5)  # as shown


def test_binding_survives_save_reload_and_rename(tmp_path):
    obj = u.make_sphere()
    e1, e2 = u.add_landmarks(obj, [1, 2])
    e2.plastic_landmark.anchor = True
    e2.plastic_landmark.weight = 2.5
    obj.name = "Renamed"
    assert e1.plastic_landmark.target.name == "Renamed"
    path = str(tmp_path / "landmarks.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects["Renamed"]
    lms = {e.plastic_landmark.vertex: (e.plastic_landmark.anchor, e.plastic_landmark.weight)
           for e in data.landmark_empties(obj)}
    assert lms == {1: (False, 1.0), 2: (True, 2.5)}


def test_bind_empty_to_nearest_vertex():
    obj = u.make_sphere(location=(0, 0, 1))
    verts = data.base_coords(obj.data)
    empty = bpy.data.objects.new("Loose", None)
    bpy.context.scene.collection.objects.link(empty)
    empty.location = verts[11] * 1.05 + np.array([0, 0, 1])
    bpy.context.view_layer.update()
    for o in bpy.context.selected_objects:
        o.select_set(False)
    empty.select_set(True)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.plastic_deform.bind_landmarks() == {'FINISHED'}
    assert empty.plastic_landmark.target == obj and empty.plastic_landmark.vertex == 11
    assert empty in data.landmark_empties(obj)


def test_reset_and_remove():
    obj = u.make_sphere()
    e1, e2 = u.add_landmarks(obj, [4, 6])
    home = np.array(e1.location)
    e1.location = (5, 5, 5)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.plastic_deform.reset_landmarks(name=e1.name) == {'FINISHED'}
    assert np.allclose(e1.location, home, atol=1e-6)
    bpy.ops.plastic_deform.remove_landmark(name=e2.name)
    assert [e.plastic_landmark.vertex for e in data.landmark_empties(obj)] == [4]


def test_panel_list_selects_landmark():
    obj = u.make_sphere()
    (e,) = u.add_landmarks(obj, [8])
    bpy.context.view_layer.objects.active = obj
    obj.plastic_deform.active_index = bpy.data.objects.find(e.name)
    assert bpy.context.view_layer.objects.active == e and e.select_get()
    assert data.mesh_for(bpy.context) == obj  # the panel keeps showing the mesh
