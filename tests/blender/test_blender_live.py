"""Live mode: moving a landmark Empty of a live mesh re-solves it (debounced, one solve per
object, a solve in flight restarts from the newest targets, warm-started). Headless there are no
timers: the tests call the depsgraph handler and ``live.pump()`` with a controlled clock."""

import time

import bpy
import numpy as np
import pytest

from plastic_deform.operators import api, data, jobs, live
from plastic_deform.operators.state import session

import bl_util as u


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


@pytest.fixture
def clock(monkeypatch):
    c = Clock()
    monkeypatch.setattr(live, "now", c)
    return c


def _handler_installed():
    return live.on_depsgraph_update in bpy.app.handlers.depsgraph_update_post


def _settle(clock, obj, timeout=120.0):
    """Advance past the debounce and pump until nothing is pending or running."""
    end = time.perf_counter() + timeout
    clock.t += live.DEBOUNCE + 0.01
    while live.pump():
        assert time.perf_counter() < end, "live solve did not finish"
        clock.t += 0.05
        time.sleep(0.005)
    assert jobs.running(obj) is None


def _live_ball(clock, max_iters=30):
    obj = u.make_sphere()
    obj.plastic_deform.max_iters = max_iters
    top, _bottom, target = u.pole_setup(obj, pull=0.3)
    obj.plastic_deform.live = True
    _settle(clock, obj)  # enabling solves once
    assert _handler_installed()
    assert obj.data.shape_keys is not None and data.STATE in obj.data
    (pull,) = [e for e in data.landmark_empties(obj) if not e.plastic_landmark.anchor]
    return obj, top, pull


def _move(empty, dx):
    empty.location.x += dx
    bpy.context.view_layer.update()  # may run the handler itself; calling it again is harmless
    live.on_depsgraph_update(bpy.context.scene, bpy.context.evaluated_depsgraph_get())


def test_handler_only_while_something_is_live(clock):
    assert not _handler_installed()
    obj = u.make_sphere()
    u.pole_setup(obj)
    obj.plastic_deform.live = True  # only marks the object: pump() acts on it
    assert not _handler_installed() and live.tracking(obj) is None
    live.pump()
    assert _handler_installed() and live.tracking(obj) is not None
    obj.plastic_deform.live = False
    live.pump()
    assert not _handler_installed() and live.tracking(obj) is None


def test_moving_an_empty_resolves_after_debounce(clock):
    obj, top, pull = _live_ball(clock)
    _move(pull, 0.15)
    st = live.tracking(obj)
    assert st.pending is not None
    clock.t += 0.1
    live.pump()
    assert jobs.running(obj) is None  # still inside the debounce
    _move(pull, 0.05)  # a second change restarts the debounce
    clock.t += live.DEBOUNCE - 0.05
    live.pump()
    assert jobs.running(obj) is None
    clock.t += 0.1
    live.pump()
    job = jobs.running(obj)
    assert job is not None and job.preview and st.job is job
    _settle(clock, obj)
    assert job.state == "finished", job.message
    co = u.world_key_coords(obj, "Plastic Deform")
    assert np.linalg.norm(co[top] - np.array(pull.matrix_world.translation)) < 0.01 * obj.dimensions.length


def test_live_overwrites_one_key_even_with_new_key_per_solve(clock):
    obj, _top, pull = _live_ball(clock, max_iters=3)
    obj.plastic_deform.new_key = True
    _move(pull, 0.05)
    _settle(clock, obj)
    _move(pull, 0.05)
    _settle(clock, obj)
    assert [k.name for k in obj.data.shape_keys.key_blocks] == ["Basis", "Plastic Deform"]


def test_nothing_relevant_moved_nothing_happens(clock):
    obj, _top, _pull = _live_ball(clock)
    other = u.make_sphere(name="Other", location=(4, 0, 0))
    other.location.y += 1.0
    bpy.context.view_layer.update()
    live.on_depsgraph_update(bpy.context.scene, None)
    assert live.tracking(obj).pending is None and not live.pump()
    n = 200
    t = time.process_time()            # CPU time: a busy machine does not stretch it
    for _ in range(n):
        live.on_depsgraph_update(bpy.context.scene, None)
    per_call = (time.process_time() - t) / n
    assert per_call < 0.002, f"{per_call * 1000:.2f} ms CPU per depsgraph update"
    assert live.tracking(obj).pending is None


def test_change_during_solve_cancels_and_restarts(clock, gated):
    obj = u.make_sphere()
    u.pole_setup(obj)
    obj.plastic_deform.live = True
    clock.t += live.DEBOUNCE + 0.01
    live.pump()
    first = jobs.running(obj)
    assert first is not None  # the gated stand-in runs until cancelled
    (pull,) = [e for e in data.landmark_empties(obj) if not e.plastic_landmark.anchor]
    _move(pull, 0.2)
    _move(pull, 0.1)
    newest = data.gather(obj).targets
    clock.t += live.DEBOUNCE + 0.01
    seen = set()
    end = time.perf_counter() + 5
    while (job := jobs.running(obj)) is first or job is None:
        live.pump()
        seen.update(id(j) for j in session.each("job"))
        assert len([j for j in session.each("job") if j.problem.uid == obj.session_uid]) <= 1
        assert time.perf_counter() < end
        time.sleep(0.002)
    assert first.state == "cancelled" and live.tracking(obj).restarts == 1
    assert np.allclose(job.problem.targets, newest)
    assert len(gated) == 2  # never two solves on the object at once: the second began after
    job.stop()


def test_live_result_matches_cold_solve(clock):
    obj, _top, pull = _live_ball(clock)
    _move(pull, 0.1)
    _settle(clock, obj)
    warm = live.tracking(obj).last_result
    assert warm is not None and not warm.cancelled
    obj.plastic_deform.live = False
    obj.plastic_deform.warm_start = False
    cold = api.solve(obj, max_iters=30, write_key=False)
    assert np.abs(warm.vertices - cold.vertices).max() < 0.002 * obj.dimensions.length


def test_live_warm_start_needs_fewer_iterations(clock):
    obj, _top, pull = _live_ball(clock)
    _move(pull, 0.1)
    _settle(clock, obj)
    warm = live.tracking(obj).last_result
    obj.plastic_deform.live = False
    obj.plastic_deform.warm_start = False
    cold = api.solve(obj, max_iters=30, write_key=False)
    assert len(warm.iterations) < len(cold.iterations), (len(warm.iterations), len(cold.iterations))


def test_file_load_and_unregister_drop_handler(clock, tmp_path):
    import plastic_deform

    obj = u.make_sphere()
    u.pole_setup(obj)
    obj.plastic_deform.live = True
    path = str(tmp_path / "live.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_empty=True)
    assert not _handler_installed() and not session.each("live")
    bpy.ops.wm.open_mainfile(filepath=path)  # a file with a live object re-installs it
    assert _handler_installed()
    obj = bpy.data.objects["Ball"]
    assert live.tracking(obj) is not None and live.tracking(obj).pending is None  # nothing moved
    plastic_deform.unregister()
    try:
        assert not _handler_installed() and not session.each("live")
    finally:
        plastic_deform.register()


def test_timer_tick_runs_while_pending(clock):
    obj = u.make_sphere()
    u.pole_setup(obj)
    assert live.tick() is None  # nothing live: the timer unregisters itself
    obj.plastic_deform.live = True
    assert live.tick() == live.INTERVAL  # pending (debounce): keep ticking
    obj.plastic_deform.live = False
    assert live.tick() is None
