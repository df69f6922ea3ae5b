"""Solve through the operator (EXEC_DEFAULT, synchronous) and the pipeline API: the result is a
shape key, landmark vertices reach their targets, transforms, quads, undo and input faults."""

import bmesh
import bpy
import numpy as np
import pytest
from mathutils import Vector

from plastic_deform.operators import api, data

import bl_util as u

FAST = dict(max_iters=8)

def _fast(obj, **kw):
    for name, value in dict(FAST, **kw).items():
        setattr(obj.plastic_deform, name, value)


def _solve(obj):
    bpy.context.view_layer.objects.active = obj
    return bpy.ops.plastic_deform.solve('EXEC_DEFAULT')


def test_solve_writes_shape_key_and_reaches_targets(capsys):
    obj = u.make_sphere()
    _fast(obj)
    basis = data.base_coords(obj.data)
    top, bottom, target = u.pole_setup(obj)
    assert _solve(obj) == {'FINISHED'}
    keys = obj.data.shape_keys.key_blocks
    assert [k.name for k in keys] == ["Basis", "Plastic Deform"]
    key = keys["Plastic Deform"]
    assert key.value == 1.0 and key.relative_key == keys["Basis"]
    assert np.array_equal(data.base_coords(obj.data), basis)  # Basis untouched
    co = u.world_key_coords(obj, "Plastic Deform")
    diag = np.linalg.norm(basis.max(0) - basis.min(0))
    assert np.linalg.norm(co[top] - target) < 0.02 * diag
    assert np.linalg.norm(co[bottom] - basis[bottom]) < 1e-5  # anchor held
    lines = [line for line in capsys.readouterr().out.splitlines() if "iteration" in line]
    assert lines and "landmark error" in lines[0] and "% of size" in lines[0]
    # plastic state kept per loop triangle and shown as face colors
    m = len(obj.data.loop_triangles)
    assert len(obj.data[data.STATE]) == 6 * m
    attr = obj.data.attributes[data.STRETCH]
    assert attr.domain == 'FACE' and attr.data_type == 'FLOAT_COLOR'


def test_second_solve_overwrites_or_adds_key_and_warm_starts():
    obj = u.make_sphere()
    _fast(obj)
    u.pole_setup(obj)
    assert _solve(obj) == {'FINISHED'}
    assert data.gather(obj).warm_start is not None
    assert _solve(obj) == {'FINISHED'}
    assert len(obj.data.shape_keys.key_blocks) == 2
    obj.plastic_deform.new_key = True
    assert _solve(obj) == {'FINISHED'}
    names = [k.name for k in obj.data.shape_keys.key_blocks]
    assert names == ["Basis", "Plastic Deform", "Plastic Deform.001"]
    assert obj.active_shape_key.name == "Plastic Deform.001"
    obj.plastic_deform.warm_start = False
    assert data.gather(obj).warm_start is None


def test_existing_keys_untouched():
    obj = u.make_sphere()
    _fast(obj)
    obj.shape_key_add(name="Basis", from_mix=False)
    other = obj.shape_key_add(name="Smile", from_mix=False)
    other.data[0].co.x += 0.25
    before = [np.array([d.co[:] for d in k.data]) for k in obj.data.shape_keys.key_blocks]
    u.pole_setup(obj)
    assert _solve(obj) == {'FINISHED'}
    keys = obj.data.shape_keys.key_blocks
    assert [k.name for k in keys] == ["Basis", "Smile", "Plastic Deform"]
    for k, co in zip(keys, before):
        assert np.array_equal(np.array([d.co[:] for d in k.data]), co)


def test_api_solve_without_operator(capsys):
    obj = u.make_sphere()
    top, _bottom, target = u.pole_setup(obj)
    seen = []
    result = api.solve(obj, max_iters=6, verbose=True, progress=lambda it, v: seen.append(it.index))
    assert not result.cancelled and len(result.iterations) == len(seen) > 1
    assert seen == sorted(seen)
    assert result.vertices.shape == (len(obj.data.vertices), 3)
    assert obj.active_shape_key.name == "Plastic Deform"
    assert "iteration" in capsys.readouterr().out
    dry = api.solve(obj, max_iters=2, write_key=False)
    assert dry.vertices.shape == result.vertices.shape


@pytest.mark.parametrize("setup", ["rotated_scaled", "parented"])
def test_transformed_objects(setup):
    if setup == "rotated_scaled":
        obj = u.make_sphere(location=(2, -1, 0.5), rotation=(0.4, -0.7, 1.1))
        obj.scale = (2.0, 0.5, 1.3)
    else:
        parent = bpy.data.objects.new("Rig", None)
        bpy.context.scene.collection.objects.link(parent)
        parent.location = (0, 3, 0)
        parent.rotation_euler = (0.0, 0.0, 0.9)
        parent.scale = (1.5, 1.5, 0.7)
        obj = u.make_sphere()
        obj.parent = parent
        obj.location = (1, 0, 0)
    bpy.context.view_layer.update()
    _fast(obj)
    top, bottom, target = u.pole_setup(obj, pull=0.3)
    assert _solve(obj) == {'FINISHED'}
    co = u.world_key_coords(obj, "Plastic Deform")
    size = obj.dimensions.length
    assert np.linalg.norm(co[top] - target) < 0.02 * size
    rest = np.array(obj.matrix_world @ Vector(data.base_coords(obj.data)[bottom]))
    assert np.linalg.norm(co[bottom] - rest) < 1e-4


def test_quads():
    obj = u.make_grid(cuts=10)
    _fast(obj)
    verts = data.base_coords(obj.data)
    corners = [int(np.argmin(verts @ d)) for d in ((1, 1, 0), (-1, 1, 0), (1, -1, 0), (-1, -1, 0))]
    centre = int(np.argmin(np.linalg.norm(verts, axis=1)))
    empties = u.add_landmarks(obj, corners + [centre])
    for e in empties[:4]:
        e.plastic_landmark.anchor = True
    empties[4].location.z += 0.3
    bpy.context.view_layer.update()
    assert all(len(p.vertices) == 4 for p in obj.data.polygons)
    assert _solve(obj) == {'FINISHED'}
    co = u.world_key_coords(obj, "Plastic Deform")
    assert co[centre, 2] > 0.15
    assert len(obj.data.attributes[data.STRETCH].data) == len(obj.data.polygons)


def test_anchor_vertex_group():
    obj = u.make_sphere()
    _fast(obj)
    verts = data.base_coords(obj.data)
    low = np.flatnonzero(verts[:, 2] < -0.5).tolist()
    group = obj.vertex_groups.new(name="Hold")
    group.add(low, 1.0, 'REPLACE')
    obj.plastic_deform.anchor_group = "Hold"
    top = int(np.argmax(verts[:, 2]))
    (e,) = u.add_landmarks(obj, [top])
    e.location.z += 0.3
    assert set(data.gather(obj).fixed) == set(low)
    assert _solve(obj) == {'FINISHED'}
    co = u.world_key_coords(obj, "Plastic Deform")
    assert np.abs(co[low] - verts[low]).max() < 1e-5
    obj.plastic_deform.anchor_group = "Gone"
    with pytest.raises(RuntimeError, match="Anchor vertex group 'Gone' no longer exists"):
        _solve(obj)


def test_mode_falloff_and_protect_group_reach_the_solver():
    obj = u.make_sphere()
    _fast(obj)
    verts = data.base_coords(obj.data)
    band = np.flatnonzero(np.abs(verts[:, 2]) < 0.3).tolist()
    obj.vertex_groups.new(name="Keep").add(band, 1.0, 'REPLACE')
    s = obj.plastic_deform
    s.mode, s.falloff, s.protect_group = 'grow', 60.0, "Keep"
    u.pole_setup(obj)
    problem = data.gather(obj)
    assert (problem.settings.mode, problem.settings.falloff) == ("grow", pytest.approx(0.6))
    np.testing.assert_array_equal(np.flatnonzero(problem.protect == 1.0), band)
    assert _solve(obj) == {'FINISHED'}
    tris, _ = data.triangles(obj.data)
    state = data.saved_state(obj.data, tris).as_array()
    held = np.isin(problem.triangles, band).all(axis=1)
    np.testing.assert_allclose(state[held], np.tile([1, 0, 1, 0, 0, 0], (held.sum(), 1)), atol=1e-6)
    s.protect_group = "Gone"
    with pytest.raises(RuntimeError, match="Protect vertex group 'Gone' no longer exists"):
        _solve(obj)


def test_undo_restores_previous_state():
    bpy.ops.ed.undo_push(message="start")  # the bpy module starts with undo off
    obj = u.make_sphere()
    _fast(obj)
    u.pole_setup(obj)
    bpy.ops.ed.undo_push(message="landmarks")
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.plastic_deform.solve('EXEC_DEFAULT', True) == {'FINISHED'}
    assert bpy.data.objects["Ball"].data.shape_keys is not None
    bpy.ops.ed.undo()
    obj = bpy.data.objects["Ball"]
    assert obj.data.shape_keys is None and data.STATE not in obj.data
    assert len(data.landmark_empties(obj)) == 2


# ---- faults: a clear report, nothing written ------------------------------------------------


def _unchanged(obj):
    return obj.data.shape_keys is None and data.STATE not in obj.data


def test_no_landmarks():
    obj = u.make_sphere()
    with pytest.raises(RuntimeError, match="no landmarks to pull"):
        _solve(obj)
    u.add_landmarks(obj, [0], anchor=True)
    with pytest.raises(RuntimeError, match="no landmarks to pull"):
        _solve(obj)
    assert _unchanged(obj)


def test_non_manifold_selects_edges():
    obj = u.make_grid(cuts=6)
    _fast(obj)
    u.select_vertices(obj, [])
    bm = bmesh.from_edit_mesh(obj.data)
    edge = next(ed for ed in bm.edges if len(ed.link_faces) == 2)
    fin = bm.verts.new(edge.verts[0].co + Vector((0, 0, 0.3)))
    bm.faces.new((edge.verts[0], edge.verts[1], fin))  # a third face on an interior edge
    bmesh.update_edit_mesh(obj.data)
    bpy.ops.object.mode_set(mode='OBJECT')
    verts = data.base_coords(obj.data)
    (e,) = u.add_landmarks(obj, [0])
    e.location.z += 0.2
    with pytest.raises(RuntimeError, match=r"1 non-manifold edges \(selected\).*manifold surface"):
        _solve(obj)
    selected = [tuple(sorted(ed.vertices)) for ed in obj.data.edges if ed.select]
    assert len(selected) == 1 and len(verts) == len(obj.data.vertices)
    assert _unchanged(obj)


def test_flipped_face():
    obj = u.make_sphere()
    face = obj.data.polygons[0]
    face_edges = {tuple(sorted(k)) for k in face.edge_keys}
    face.flip()                                        # its normal now disagrees with its neighbors'
    far = int(np.argmax(data.base_coords(obj.data) @ np.array(obj.data.vertices[face.vertices[0]].co) * -1))
    (e,) = u.add_landmarks(obj, [far])
    e.location.z += 0.2
    with pytest.raises(RuntimeError, match=r"Face normals disagree across \d+ edges \(selected\)"):
        _solve(obj)
    selected = {tuple(sorted(ed.vertices)) for ed in obj.data.edges if ed.select}
    assert selected and selected <= face_edges
    assert _unchanged(obj)


def test_zero_area_faces():
    obj = u.make_sphere()
    tri = obj.data.polygons[0].vertices[:]
    obj.data.vertices[tri[0]].co = obj.data.vertices[tri[1]].co
    far = int(np.argmax(data.base_coords(obj.data) @ np.array(obj.data.vertices[tri[0]].co) * -1))
    (e,) = u.add_landmarks(obj, [far])
    e.location.z += 0.2
    with pytest.raises(RuntimeError, match=r"zero-area faces \(selected\)"):
        _solve(obj)
    assert obj.data.polygons[0].select
    assert _unchanged(obj)


def test_deleted_and_unbound_empties_are_ignored():
    obj = u.make_sphere()
    _fast(obj)
    e1, e2, e3 = u.add_landmarks(obj, [0, 1, 2])
    bpy.data.objects.remove(e1)
    e2.plastic_landmark.target = None
    assert data.gather(obj).landmarks == [2]
    bpy.data.objects.remove(e3)
    with pytest.raises(RuntimeError, match="no landmarks"):
        _solve(obj)


def test_topology_changed_after_binding():
    obj = u.make_sphere()
    _fast(obj)
    last = len(obj.data.vertices) - 1
    (e,) = u.add_landmarks(obj, [last])
    e.location.z += 0.2
    u.select_vertices(obj, [3])
    bm = bmesh.from_edit_mesh(obj.data)
    bmesh.ops.delete(bm, geom=[v for v in bm.verts if v.select], context='VERTS')
    bmesh.update_edit_mesh(obj.data)
    bpy.ops.object.mode_set(mode='OBJECT')
    with pytest.raises(RuntimeError, match="mesh was edited after"):
        _solve(obj)
    assert _unchanged(obj)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.plastic_deform.rebind_landmarks() == {'FINISHED'}
    assert e.plastic_landmark.vertex == len(obj.data.vertices) - 1


@pytest.mark.parametrize("which", ["empty", "object"])
def test_nan_transforms(which):
    obj = u.make_sphere()
    (e,) = u.add_landmarks(obj, [0])
    (e if which == "empty" else obj).location.x = float("nan" if which == "empty" else "inf")
    with pytest.raises(RuntimeError, match="invalid transform"):
        _solve(obj)
    assert _unchanged(obj)


def test_duplicate_binding():
    obj = u.make_sphere()
    (e,) = u.add_landmarks(obj, [5])
    twin = e.copy()
    bpy.context.scene.collection.objects.link(twin)
    with pytest.raises(RuntimeError, match="bound to the same vertex 5"):
        _solve(obj)


def test_edit_mode_solve_leaves_edit_mode():
    obj = u.make_sphere()
    _fast(obj)
    u.pole_setup(obj)
    u.select_vertices(obj, [0])
    assert bpy.ops.plastic_deform.solve('EXEC_DEFAULT') == {'FINISHED'}
    assert obj.mode == 'OBJECT' and obj.data.shape_keys is not None


def test_all_weights_zero():
    obj = u.make_sphere()
    (e,) = u.add_landmarks(obj, [0])
    e.plastic_landmark.weight = 0.0
    with pytest.raises(RuntimeError, match="weight 0"):
        _solve(obj)


def test_flipped_face_reports_orientation():
    obj = u.make_grid(cuts=6)
    obj.data.polygons[10].flip()
    (e,) = u.add_landmarks(obj, [0])
    e.location.z += 0.2
    with pytest.raises(RuntimeError, match=r"normals disagree across \d+ edges \(selected\)"):
        _solve(obj)
    assert any(ed.select for ed in obj.data.edges)


def test_solves_base_mesh_not_modifier_result():
    obj = u.make_sphere()
    _fast(obj)
    obj.modifiers.new("Subdiv", 'SUBSURF').levels = 2
    u.pole_setup(obj)
    problem = data.gather(obj)
    assert len(problem.vertices) == len(obj.data.vertices)
    assert _solve(obj) == {'FINISHED'}
    assert len(obj.data.shape_keys.key_blocks["Plastic Deform"].data) == len(obj.data.vertices)


def test_plastic_state_survives_reload_and_drops_on_topology_change(tmp_path):
    obj = u.make_sphere()
    _fast(obj)
    u.pole_setup(obj)
    assert _solve(obj) == {'FINISHED'}
    path = str(tmp_path / "state.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects["Ball"]
    state = data.gather(obj).warm_start
    assert state is not None and state.as_array().shape == (len(obj.data.loop_triangles), 6)
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bmesh.ops.subdivide_edges(bm, edges=bm.edges[:3], cuts=1)
    bm.to_mesh(obj.data)
    bm.free()
    assert data.saved_state(obj.data, data.triangles(obj.data)[0]) is None


def test_api_rejects_unknown_setting():
    obj = u.make_sphere()
    u.pole_setup(obj)
    with pytest.raises(api.PlasticError, match="unknown settings: smoothness"):
        api.solve(obj, smoothness=3)


def _cold_then_warm(pull=0.4):
    obj = u.make_sphere()
    u.pole_setup(obj, pull=pull)
    cold = api.solve(obj, max_iters=30)
    assert not cold.cancelled
    warm_state = data.gather(obj).warm_start
    warm = api.solve(obj, max_iters=30)
    return obj, cold, warm_state, warm


def test_warm_start_resumes_state_alpha_thickness_and_shape():
    """A second solve with the same targets starts from the stored plastic state, the α and
    thickness its continuation reached and the shape key it wrote, and ends at the same shape."""
    obj, cold, warm_state, warm = _cold_then_warm()
    assert warm_state is not None
    assert np.array_equal(warm_state.as_array(), cold.plastic.as_array())
    assert warm_state.alpha == pytest.approx(cold.plastic.alpha, rel=1e-9)
    assert warm_state.thickness == pytest.approx(cold.plastic.thickness, rel=1e-9)
    assert np.allclose(warm_state.vertices, cold.vertices, atol=1e-6)  # the key, float32
    size = obj.dimensions.length
    assert np.abs(warm.vertices - cold.vertices).max() < 0.002 * size
    assert warm.iterations[0].landmark_max < 1e-3 * size  # starts where the cold solve ended


def test_warm_start_takes_fewer_iterations():
    _obj, cold, _state, warm = _cold_then_warm()
    assert len(warm.iterations) < len(cold.iterations), (len(warm.iterations), len(cold.iterations))


def test_warm_start_vertices_only_from_matching_key():
    obj = u.make_sphere()
    _fast(obj, max_iters=3)
    u.pole_setup(obj)
    assert _solve(obj) == {'FINISHED'}
    assert data.gather(obj).warm_start.vertices is not None
    obj.data.shape_keys.key_blocks["Basis"].data[5].co.x += 0.05  # Basis sculpted
    state = data.gather(obj).warm_start
    assert state is not None and state.vertices is None and state.alpha is not None
    obj.data.shape_keys.key_blocks["Basis"].data[5].co.x -= 0.05
    assert data.gather(obj).warm_start.vertices is not None
    obj.shape_key_remove(obj.data.shape_keys.key_blocks["Plastic Deform"])  # key deleted
    state = data.gather(obj).warm_start
    assert state is not None and state.vertices is None


def test_settings_panel_values_reach_solver():
    obj = u.make_sphere()
    s = obj.plastic_deform
    from math import log10
    from plastic_deform.solver import Settings
    assert s.smoothness == pytest.approx(log10(Settings().alpha), abs=1e-4)  # log10 slider
    s.smoothness = -3.0
    assert s.alpha == pytest.approx(1e-3, rel=1e-5)
    s.landmark_tolerance = 0.5
    s.thickness = 0.004
    settings = s.solver_settings()
    assert settings.alpha == pytest.approx(1e-3) and settings.landmark_tolerance == 0.5
    assert settings.thickness == 0.004
    s.alpha = 0.0
    assert s.smoothness == -10.0
    s2 = u.make_sphere(name="B2").plastic_deform.solver_settings()
    assert s2 == Settings().replace(backend=s2.backend)
