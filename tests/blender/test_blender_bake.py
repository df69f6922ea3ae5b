"""Baking: *Bake to Shape Key* freezes the result key; *Bake Animation* solves each frame of
animated Empties and keyframes one shape key per frame, so playback needs no solver. Headless
there is no event loop: the operators run synchronously, the modal path is driven by calling
``modal()`` with the events the window manager would send, ``Bake.pump()`` directly otherwise."""

import time

import bpy
import numpy as np
import pytest

from plastic_deform.operators import api, bake, data, jobs

import bl_util as u

FRAMES = (1, 2, 3)


def _ball(max_iters=10):
    """A small sphere pulled at its top, the pull Empty keyframed along x on FRAMES."""
    obj = u.make_sphere(subdivisions=2)
    obj.plastic_deform.max_iters = max_iters
    u.pole_setup(obj, pull=0.2)
    (pull,) = [e for e in data.landmark_empties(obj) if not e.plastic_landmark.anchor]
    x0 = pull.location.x
    for i, f in enumerate(FRAMES):
        pull.location.x = x0 + 0.1 * i
        pull.keyframe_insert("location", frame=f)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = FRAMES[0], FRAMES[-1]
    scene.frame_set(FRAMES[0])
    bpy.context.view_layer.objects.active = obj
    return obj, pull


def _names(obj):
    keys = obj.data.shape_keys
    return [k.name for k in keys.key_blocks] if keys else []


def _key(obj, name):
    return data.key_coords(obj.data.shape_keys.key_blocks[name])


def _baked():
    return [f"Plastic Deform f{f:04d}" for f in FRAMES]


def _cold(obj):
    """A separate cold solve of each frame's targets (nothing written)."""
    obj.plastic_deform.warm_start = False
    out = []
    for f in FRAMES:
        bpy.context.scene.frame_set(f)
        out.append(api.solve(obj, write_key=False))
    obj.plastic_deform.warm_start = True
    return out


def _evaluated(obj):
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    co = np.empty(len(ev.data.vertices) * 3, np.float32)
    ev.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def _state(obj):
    mesh = obj.data
    return {p: (np.array(mesh[p]).tolist() if p == data.STATE else mesh[p])
            for p in bake._STATE_PROPS if p in mesh}


def test_bake_to_key_copies_exactly_and_survives_a_solve():
    obj, pull = _ball(max_iters=3)
    api.solve(obj)
    result = _key(obj, "Plastic Deform")
    assert bpy.ops.plastic_deform.bake_shape_key(name="Frozen") == {'FINISHED'}
    frozen = obj.data.shape_keys.key_blocks["Frozen"]
    assert np.array_equal(data.key_coords(frozen), result)
    assert frozen.value == 0.0 and frozen.relative_key == obj.data.shape_keys.reference_key
    pull.location.x += 0.15
    api.solve(obj)  # the live/solve key changes, the bake does not
    assert not np.allclose(_key(obj, "Plastic Deform"), result, atol=1e-4)
    assert np.array_equal(_key(obj, "Frozen"), result)
    assert bpy.ops.plastic_deform.bake_shape_key(name="Frozen") == {'FINISHED'}
    assert _names(obj) == ["Basis", "Plastic Deform", "Frozen", "Frozen.001"]
    assert np.array_equal(_key(obj, "Frozen.001"), _key(obj, "Plastic Deform"))


def test_bake_to_key_follows_new_key_per_solve():
    obj, _pull = _ball(max_iters=2)
    obj.plastic_deform.new_key = True
    api.solve(obj)
    api.solve(obj)  # Plastic Deform.001 holds the newest result
    assert bpy.ops.plastic_deform.bake_shape_key() == {'FINISHED'}
    assert np.array_equal(_key(obj, "Plastic Bake"), _key(obj, "Plastic Deform.001"))


def test_bake_to_key_refuses_without_result_and_while_solving(gated):
    obj, _pull = _ball()
    with pytest.raises(RuntimeError, match="no result to bake"):
        bpy.ops.plastic_deform.bake_shape_key()
    obj.shape_key_add(name="Basis")  # keys, but still no result key
    with pytest.raises(RuntimeError, match="no result to bake"):
        bpy.ops.plastic_deform.bake_shape_key()
    obj.shape_key_add(name="Plastic Deform")
    job = jobs.start(obj)
    with pytest.raises(RuntimeError, match="solve is running"):
        bpy.ops.plastic_deform.bake_shape_key()
    assert not bpy.ops.plastic_deform.bake_animation.poll()
    job.stop()
    assert _names(obj) == ["Basis", "Plastic Deform"]


def test_baked_frames_reproduce_per_frame_solves(monkeypatch):
    """Each frame's key equals a separate cold solve of that frame's targets. Tolerance 2e-3 of
    the size: the solves stop once the landmarks are within 0.1% of the size (landmark
    tolerance), so two starts may end that far apart; measured 1e-8..8e-7 here. frame_set(f)
    then shows exactly that key in the evaluated mesh, without solving."""
    obj, _pull = _ball()
    starts = []
    real = jobs.start

    def spy(o, **kw):
        job = real(o, **kw)
        starts.append(job.problem.warm_start)
        return job

    monkeypatch.setattr(jobs, "start", spy)
    obj.plastic_deform.warm_start = False  # the panel's: the bake continues frame to frame anyway
    scene = bpy.context.scene
    scene.frame_set(2)
    b = u.finish(bake.Bake(obj, scene, FRAMES))
    monkeypatch.undo()
    assert b.state == "finished", b.message
    assert scene.frame_current == 2
    assert starts[0] is None and all(s is not None for s in starts[1:])  # warm frame to frame
    assert not obj.plastic_deform.warm_start
    assert _names(obj) == ["Basis"] + _baked()  # no result key before: none after either
    assert data.STATE not in obj.data
    size = obj.dimensions.length
    cold = _cold(obj)
    for f, name, ref in zip(FRAMES, _baked(), cold):
        assert np.abs(_key(obj, name) - ref.vertices).max() < 2e-3 * size, name
        scene.frame_set(f)
        assert np.abs(_evaluated(obj) - _key(obj, name)).max() < 1e-5, f
        values = [k.value for k in obj.data.shape_keys.key_blocks[1:]]
        assert values == [float(g == f) for g in FRAMES]
    # Measured here: warm 3+2+3 = 8 iterations, cold 3+3+3 = 9. Not general: a 6x6 grid bent
    # at one corner took warm 3+10+9 against cold 3+3+3, and its warm frames ended 0.7-1% of
    # the size away from the cold ones (path dependence), so only this case is asserted.
    cold_steps = [jobs.steps(r) for r in cold]
    assert sum(b.steps) <= sum(cold_steps), (b.steps, cold_steps)


def test_bake_without_continue_equals_cold_solves():
    """Continue Frame to Frame off: every frame is a cold solve, equal to float32 storage."""
    obj, _pull = _ball()
    api.solve(obj)  # a previous result that a cold bake must not start from
    before = _key(obj, "Plastic Deform")
    assert bpy.ops.plastic_deform.bake_animation(warm_start=False) == {'FINISHED'}
    assert obj.plastic_deform.warm_start  # the panel setting is put back
    cold = _cold(obj)
    for name, ref in zip(_baked(), cold):
        assert np.abs(_key(obj, name) - ref.vertices).max() < 1e-6, name
    key = obj.data.shape_keys.key_blocks["Plastic Deform"]  # put back, silent during playback
    assert np.array_equal(data.key_coords(key), before) and key.value == 0.0


def test_keyframes_play_one_key_per_frame():
    obj, _pull = _ball(max_iters=2)
    assert bpy.ops.plastic_deform.bake_animation() == {'FINISHED'}
    scene = bpy.context.scene
    blocks = [obj.data.shape_keys.key_blocks[n] for n in _baked()]

    def values(frame, sub=0.0):
        scene.frame_set(frame, subframe=sub)
        return [round(k.value, 6) for k in blocks]

    assert values(0) == [1, 0, 0] and values(5) == [0, 0, 1]  # the ends hold
    assert values(1, 0.25) == [0.75, 0.25, 0]  # subframes blend the two neighbours linearly
    assert sum(values(2)) == 1


def test_escape_mid_bake_leaves_nothing_half_done():
    """Esc while frame 2 solves: no new baked keys, the previous bake, the result key, plastic
    state, stretch colors, frame and Live are as before."""
    obj, pull = _ball(max_iters=3)
    assert bpy.ops.plastic_deform.bake_animation() == {'FINISHED'}
    api.solve(obj)
    pull.location.z += 0.1  # the current targets differ from the last solve
    obj.plastic_deform.live = True
    scene = bpy.context.scene
    scene.frame_set(3)
    keys = [(k.name, data.key_coords(k), k.value) for k in obj.data.shape_keys.key_blocks]
    state = _state(obj)
    stretch = np.empty(len(obj.data.polygons) * 4, np.float32)
    obj.data.attributes[data.STRETCH].data.foreach_get("color", stretch)

    cls = bpy.types.PLASTIC_DEFORM_OT_bake_animation  # stands in for the operator instance
    op = type("Op", (), {})()
    op.bake = bake.Bake(obj, scene, FRAMES, preview=True)
    op.timer = bpy.context.window_manager.event_timer_add(0.1, window=bpy.context.window)
    op.reports = []
    op.report = lambda level, message: op.reports.append((level, message))
    assert not obj.plastic_deform.live  # switched off while baking
    blocks = obj.data.shape_keys.key_blocks
    assert all(blocks[n].mute for n in _baked())  # the previous bake is silent meanwhile

    def event(kind, value='NOTHING'):
        ev = type("Event", (), {"type": kind, "value": value})()
        return cls.modal(op, bpy.context, ev)

    end = time.perf_counter() + 60
    while op.bake.index < 1 or not op.bake.job.history:
        assert event('TIMER') == {'PASS_THROUGH'} and time.perf_counter() < end
        time.sleep(0.005)
    at = f"frame {op.bake.current()} ({op.bake.index + 1} of 3)"  # 2 unless frame 2 was quick
    assert event('MOUSEMOVE') == {'PASS_THROUGH'}
    assert event('ESC', 'PRESS') == {'RUNNING_MODAL'}
    while (result := event('TIMER')) == {'PASS_THROUGH'}:
        assert time.perf_counter() < end
        time.sleep(0.005)
    assert result == {'CANCELLED'}
    assert op.reports[0][0] == {'WARNING'} and at in op.reports[0][1]
    assert "nothing was baked" in op.reports[0][1]
    now = [(k.name, data.key_coords(k), k.value) for k in obj.data.shape_keys.key_blocks]
    assert [k[0] for k in now] == [k[0] for k in keys]
    for (name, co, value), (_n, co0, value0) in zip(now, keys):
        assert np.array_equal(co, co0) and value == value0, name
    assert _state(obj) == state
    after = np.empty_like(stretch)
    obj.data.attributes[data.STRETCH].data.foreach_get("color", after)
    assert np.array_equal(after, stretch)
    assert scene.frame_current == 3 and obj.plastic_deform.live
    assert not any(k.mute for k in obj.data.shape_keys.key_blocks)
    assert list(obj.data.shape_keys[bake.BAKED]) == _baked()
    assert bake.running(obj) is None and jobs.running(obj) is None


def test_rebake_replaces_the_previous_bake():
    obj, _pull = _ball(max_iters=2)
    obj.shape_key_add(name="Basis")
    obj.shape_key_add(name="Smile")
    assert bpy.ops.plastic_deform.bake_animation() == {'FINISHED'}
    first = _key(obj, _baked()[0])
    obj.data.shape_keys.key_blocks[_baked()[2]].name = "Keep"  # renamed: the artist's now
    assert bpy.ops.plastic_deform.bake_animation(frame_start=1, frame_end=2) == {'FINISHED'}
    assert _names(obj) == ["Basis", "Smile", "Keep"] + _baked()[:2]
    assert np.array_equal(_key(obj, _baked()[0]), first)
    fcurves = {fc.data_path: [p.co[0] for p in fc.keyframe_points]
               for fc in bake._fcurves(obj.data.shape_keys)}
    assert fcurves == {'key_blocks["Keep"].value': [2, 3],  # no leftovers of the first bake
                       f'key_blocks["{_baked()[0]}"].value': [1, 2],
                       f'key_blocks["{_baked()[1]}"].value': [1, 2]}
    assert list(obj.data.shape_keys[bake.BAKED]) == _baked()[:2]


def test_failing_frame_bakes_nothing():
    obj, pull = _ball(max_iters=2)
    lm = pull.plastic_landmark
    lm.keyframe_insert("weight", frame=1)
    lm.weight = 0.0
    lm.keyframe_insert("weight", frame=2)  # frame 2 has nothing to pull
    with pytest.raises(RuntimeError, match="Frame 2: .*weight 0.*Nothing was baked"):
        bpy.ops.plastic_deform.bake_animation()
    assert _names(obj) == [] and data.STATE not in obj.data
    assert bpy.context.scene.frame_current == 1
    with pytest.raises(RuntimeError, match="before start frame"):
        bpy.ops.plastic_deform.bake_animation(frame_start=3, frame_end=2)


def test_panel_shows_bake_buttons_and_progress(gated):
    from test_blender_ui import PLASTIC_DEFORM_PT_main, _draw, _texts

    obj, _pull = _ball()
    ops = [a[0] for n, a, _kw in _draw(PLASTIC_DEFORM_PT_main) if n == "operator"]
    assert "plastic_deform.bake_shape_key" in ops and "plastic_deform.bake_animation" in ops
    b = bake.Bake(obj, bpy.context.scene, FRAMES)
    log = _draw(PLASTIC_DEFORM_PT_main)
    assert "Baking frame 1 (1 of 3)" in _texts(log)
    assert "plastic_deform.bake_animation" not in [a[0] for n, a, _kw in log if n == "operator"]
    assert b.progress().startswith("Baking 'Ball': frame 1 (1 of 3), iteration")
    b.stop()
    assert b.state == "cancelled" and obj.data.shape_keys is None
