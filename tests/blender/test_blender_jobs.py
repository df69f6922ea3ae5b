"""The background path: worker thread (relaying a child process, or solving itself) + queue,
drained by ``jobs.pump()`` (what the modal timer calls; headless there is no event loop, so the
tests call it). Cancel, one solve per object, changes to the object while solving, file load
and unregister during a solve, a dying child, responsiveness."""

import subprocess
import sys
import threading
import time

import bmesh
import bpy
import numpy as np
import pytest

import plastic_deform
import plastic_deform.solver as solver
from plastic_deform.operators import data, jobs
from plastic_deform.operators.state import session
from plastic_deform.solver.backend import igl_import_error

import bl_util as u


def _started(obj):
    job = jobs.start(obj)
    end = time.perf_counter() + 5
    while not job.history:
        job.pump()
        assert time.perf_counter() < end
        time.sleep(0.001)
    return job


def _ready(obj, max_iters=6):
    obj.plastic_deform.max_iters = max_iters
    return u.pole_setup(obj)


def test_thread_delivers_progress_in_order():
    obj = u.make_sphere()
    top, _bottom, target = _ready(obj)
    job = jobs.start(obj)
    assert job.thread.is_alive() or not job.queue.empty()
    assert jobs.running(obj) is job
    u.finish(job)
    assert job.state == "finished", job.message
    assert [it["index"] for it in job.history] == list(range(len(job.history)))
    assert len(job.history) == len(job.result.iterations) >= 2
    assert all(b["elapsed"] >= a["elapsed"] for a, b in zip(job.history, job.history[1:]))
    assert jobs.running(obj) is None and not job.thread.is_alive()
    assert "wrote shape key 'Plastic Deform'" in job.message
    co = u.world_key_coords(obj, "Plastic Deform")
    assert np.linalg.norm(co[top] - target) < 0.05 * obj.dimensions.length


def test_invoke_in_background_runs_synchronously():
    obj = u.make_sphere()
    _ready(obj, max_iters=3)
    bpy.context.view_layer.objects.active = obj
    assert bpy.app.background
    assert bpy.ops.plastic_deform.solve('INVOKE_DEFAULT') == {'FINISHED'}
    assert obj.data.shape_keys.key_blocks.get("Plastic Deform") is not None


def test_cancel_is_prompt_and_leaves_mesh_unchanged(gated):
    obj = u.make_sphere()
    _ready(obj)
    job = _started(obj)
    assert gated == [job.thread]  # solved off the main thread
    t = time.perf_counter()
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.plastic_deform.cancel() == {'FINISHED'}
    u.finish(job)
    assert time.perf_counter() - t < 0.5
    assert job.state == "cancelled" and "unchanged" in job.message
    assert obj.data.shape_keys is None and data.STATE not in obj.data


def _solving(subdivisions=4, obj=None):
    """A real solve in its child process, past its first iteration."""
    if obj is None:
        obj = u.make_sphere(subdivisions=subdivisions)
        _ready(obj, max_iters=50)
    job = jobs.start(obj, preview=True)
    end = time.perf_counter() + 60
    while not job.history and not job.pump():
        assert time.perf_counter() < end
        time.sleep(0.005)
    assert job.in_process and job.child is not None and not job.done
    return obj, job


def test_cancel_stops_the_child_solve_and_keeps_the_child(monkeypatch):
    monkeypatch.setattr(jobs, "CANCEL_GRACE", 30.0)  # time enough to stop by itself
    obj, job = _solving(subdivisions=3)
    child = job.child
    job.cancel.set()
    u.finish(job)
    assert job.state == "cancelled" and "unchanged" in job.message
    assert obj.data.shape_keys is None and child.alive  # previews taken back; caches kept
    obj.plastic_deform.max_iters = 2
    again = u.finish(jobs.start(obj))
    assert again.state == "finished" and again.child is child
    assert again.result.timings["reused_shell_count"] == 1  # the set-up of the cancelled solve


def test_cancel_kills_a_child_that_does_not_stop_in_time(monkeypatch):
    monkeypatch.setattr(jobs, "CANCEL_GRACE", 0.0)
    obj, job = _solving(subdivisions=5)  # 10k triangles: a Newton step takes a second
    t = time.perf_counter()
    job.cancel.set()
    u.finish(job)
    assert time.perf_counter() - t < 0.5
    assert job.state == "cancelled" and "unchanged" in job.message
    assert not job.child.alive and obj.data.shape_keys is None


def test_next_solve_of_the_object_reuses_its_child():
    obj = u.make_sphere()
    _ready(obj, max_iters=2)
    first = u.finish(jobs.start(obj))
    data.landmark_empties(obj)[0].location.x += 0.05
    second = u.finish(jobs.start(obj))
    assert first.state == second.state == "finished" and second.child is first.child
    assert "reused_shell_count" not in first.result.timings
    assert second.result.timings["reused_shell_count"] == 1
    other = u.make_sphere(name="Other", location=(3, 0, 0))
    _ready(other, max_iters=2)
    third = u.finish(jobs.start(other))
    assert third.child is not first.child and not first.child.alive  # one idle child at most


@pytest.mark.parametrize("how", ["file load", "unregister"])
def test_child_is_stopped_with_the_file_or_the_add_on(how):
    _obj, job = _solving()
    if how == "file load":
        bpy.ops.wm.read_homefile(use_empty=True)
    else:
        plastic_deform.unregister()
        plastic_deform.register()
    assert job.state == "cancelled" and not job.thread.is_alive()
    assert not job.child.alive and not session.each("job")


@pytest.mark.parametrize("step", ["undo", "redo"])
def test_undo_or_redo_during_a_solve_cancels_it(step):
    bpy.ops.ed.undo_push(message="start")  # the bpy module starts with undo off
    obj = u.make_sphere(subdivisions=4)
    _ready(obj, max_iters=50)
    bpy.ops.ed.undo_push(message="landmarks")
    data.landmark_empties(obj)[0].location.x += 0.2
    bpy.ops.ed.undo_push(message="moved")
    if step == "redo":
        bpy.ops.ed.undo()
    _obj, job = _solving(obj=bpy.data.objects["Ball"])
    getattr(bpy.ops.ed, step)()
    assert job.state == "cancelled" and "cancelled by undo" in job.message and not session.each("job")
    assert bpy.data.objects["Ball"].data.shape_keys is None  # the previews were taken back


def test_child_that_dies_is_reported():
    obj, job = _solving()
    job.child.proc.kill()  # not a cancel: e.g. the OS killed it for memory
    u.finish(job)
    assert job.state == "failed" and job.level == 'ERROR'
    assert "solver process ended unexpectedly" in job.message
    assert obj.data.shape_keys is None


def test_one_solve_per_object(gated):
    obj = u.make_sphere()
    other = u.make_sphere(name="Other", location=(3, 0, 0))
    _ready(obj)
    job = _started(obj)
    with pytest.raises(data.PlasticError, match="already running"):
        jobs.start(obj)
    bpy.context.view_layer.objects.active = obj
    assert not bpy.ops.plastic_deform.solve.poll()
    bpy.context.view_layer.objects.active = other
    assert bpy.ops.plastic_deform.solve.poll()  # other objects can solve meanwhile
    job.stop()
    assert jobs.running(obj) is None


def _rename(obj):
    obj.name = "Elsewhere"


def _delete(obj):
    bpy.data.objects.remove(obj)


def _edit_mode(obj):
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode='EDIT')


def _edit_topology(obj):
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bm.verts.ensure_lookup_table()
    bmesh.ops.delete(bm, geom=[bm.verts[7]], context='VERTS')
    bm.to_mesh(obj.data)
    bm.free()


def _move_basis(obj):
    obj.data.vertices[7].co.x += 0.1


@pytest.mark.parametrize("change", [_rename, _delete, _edit_mode, _edit_topology, _move_basis])
def test_object_changed_while_solving_is_not_written(monkeypatch, change):
    obj = u.make_sphere()
    _ready(obj, max_iters=2)
    gate = threading.Event()
    real = solver.solve

    def slow(*args, **kw):
        gate.wait(10)
        return real(*args, **kw)

    monkeypatch.setattr(solver, "solve", slow)
    monkeypatch.setattr(jobs, "use_process", lambda: False)  # the stand-in lives in this process
    job = jobs.start(obj)
    change(obj)
    gate.set()
    u.finish(job)
    assert job.state == "refused" and "not written" in job.message, job.message
    assert job.result is not None and not job.result.cancelled  # the result is kept
    obj = bpy.data.objects.get("Ball") or bpy.data.objects.get("Elsewhere")
    if obj is not None:
        if obj.mode == 'EDIT':
            bpy.ops.object.mode_set(mode='OBJECT')
        assert obj.data.shape_keys is None and data.STATE not in obj.data


def test_worker_error_is_reported_with_selection():
    obj = u.make_grid(cuts=6)
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    edge = next(ed for ed in bm.edges if len(ed.link_faces) == 2)
    fin = bm.verts.new(edge.verts[0].co.copy())
    fin.co.z += 0.3
    bm.faces.new((edge.verts[0], edge.verts[1], fin))
    bm.to_mesh(obj.data)
    bm.free()
    (e,) = u.add_landmarks(obj, [0])
    e.location.z += 0.2
    job = u.finish(jobs.start(obj))
    assert job.state == "failed" and job.level == 'ERROR'
    assert "1 non-manifold edges (selected)" in job.message
    assert sum(ed.select for ed in obj.data.edges) == 1
    assert session.get(obj.session_uid).message == ('ERROR', job.message)


def test_file_load_stops_worker(gated):
    obj = u.make_sphere()
    _ready(obj)
    job = _started(obj)
    bpy.ops.wm.read_homefile(use_empty=True)  # runs the load_pre handler
    assert not job.thread.is_alive() and job.state == "cancelled"
    assert not session.each("job")


def test_unregister_joins_worker(gated):
    obj = u.make_sphere()
    _ready(obj)
    job = _started(obj)
    plastic_deform.unregister()
    try:
        assert not job.thread.is_alive() and job.state == "cancelled"
    finally:
        plastic_deform.register()


def _gaps(step, seconds=600.0):
    """Run a 10 ms timer loop on the main thread: call ``step()`` (True: stop), sleep 10 ms.
    Returns, per turn of the loop, the gap since the previous turn and the CPU time the other
    threads of this process used in it, and the CPU time of each ``step()``."""
    gaps, steps = [], []
    last, end = (time.perf_counter(), time.process_time(), time.thread_time()), time.perf_counter() + seconds
    while True:
        t = time.thread_time()
        done = step()
        steps.append(time.thread_time() - t)
        if done:
            return gaps, steps
        time.sleep(0.01)
        now = (time.perf_counter(), time.process_time(), time.thread_time())
        gaps.append((now[0] - last[0], (now[1] - last[1]) - (now[2] - last[2])))
        last = now
        assert now[0] < end, "the loop did not end"


def _baseline_gap(seconds=1.5):
    """The longest gap of the same loop while a CPU-bound process runs beside it (as the solve's
    child does) and nothing in this process waits: what the machine's load alone costs."""
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        end = time.perf_counter() + seconds
        gaps, _ = _gaps(lambda: time.perf_counter() > end)
    finally:
        busy.kill()
        busy.wait()
    return max(gap for gap, _ in gaps)


@pytest.mark.parametrize("backend", ["python", "igl"])
def test_main_thread_stays_responsive(backend):
    """While a ~20k-triangle mesh solves (with the live preview), no other thread of this process
    keeps the main thread's 10 ms loop waiting longer than 100 ms (or 4x its longest stall on this
    machine without a solve, when the machine is that busy), and pump() (previews, writing the
    result) takes < 100 ms CPU.

    A gap counts as ours when this process's other threads used at least half of it in CPU: a
    thread holding the GIL does, while a main thread the OS merely set aside on a busy machine
    sees none. The solve runs in a child process (``solver.worker``): in a worker thread of this
    process the GIL was held for 0.15-0.5 s by numpy sorts and SuperLU preordering (python/auto)
    and 7-27 s by igl.min_quad_with_fixed_precompute (igl), all of which froze the main thread."""
    if backend == "igl" and igl_import_error():
        pytest.skip("libigl is not installed")
    obj = u.make_sphere(subdivisions=6)  # 20480 triangles
    assert len(obj.data.polygons) > 17000
    _ready(obj, max_iters=1)
    obj.plastic_deform.backend = backend
    baseline = _baseline_gap()
    job = jobs.start(obj, preview=True)
    assert job.in_process
    gaps, pumps = _gaps(job.pump)
    assert job.state == "finished", job.message
    assert job.result.backend.startswith(backend)
    assert job.previewed >= 1 and obj.active_shape_key.name == "Plastic Deform"
    bound = max(0.1, 4 * baseline)
    longest, other = max(gaps)
    print(f"{backend}: {job.elapsed():.1f} s, max main-thread gap {longest * 1000:.0f} ms with "
          f"{other * 1000:.0f} ms CPU in other threads (baseline {baseline * 1000:.0f} ms, bound "
          f"{bound * 1000:.0f} ms), max pump {max(pumps) * 1000:.0f} ms CPU")
    assert max(pumps) < 0.1, f"pump() (incl. previews, writing the result) took {max(pumps) * 1000:.0f} ms"
    ours = [(gap, other) for gap, other in gaps if gap >= bound and other >= gap / 2]
    assert not ours, (f"other threads blocked the main thread: (gap, their CPU) {ours} s "
                      f"(baseline {baseline * 1000:.0f} ms)")


class _Modal:
    """Stands in for the operator instance: headless Blender never calls modal(), so the tests
    call PLASTIC_DEFORM_OT_solve.modal with the events the window manager would send."""

    def __init__(self, job):
        self.job = job
        self.timer = bpy.context.window_manager.event_timer_add(0.1, window=bpy.context.window)
        self.reports = []

    def report(self, level, message):
        self.reports.append((level, message))

    def event(self, kind, value='NOTHING'):
        ev = type("Event", (), {"type": kind, "value": value})()
        return bpy.types.PLASTIC_DEFORM_OT_solve.modal(self, bpy.context, ev)


def test_modal_escape_cancels(gated):
    obj = u.make_sphere()
    _ready(obj)
    op = _Modal(_started(obj))
    assert op.event('MOUSEMOVE') == {'PASS_THROUGH'}  # the UI stays usable
    assert op.event('TIMER') == {'PASS_THROUGH'}
    assert op.event('ESC', 'PRESS') == {'RUNNING_MODAL'}
    end = time.perf_counter() + 2
    while (state := op.event('TIMER')) == {'PASS_THROUGH'}:
        assert time.perf_counter() < end
    assert state == {'CANCELLED'}
    assert op.reports[0][0] == {'WARNING'} and "unchanged" in op.reports[0][1]
    assert obj.data.shape_keys is None


def test_modal_finishes_with_result():
    obj = u.make_sphere()
    _ready(obj, max_iters=3)
    op = _Modal(jobs.start(obj))
    end = time.perf_counter() + 60
    while (state := op.event('TIMER')) == {'PASS_THROUGH'}:
        assert time.perf_counter() < end
        time.sleep(0.01)
    assert state == {'FINISHED'}
    assert op.reports == [({'INFO'}, op.job.message)] and obj.active_shape_key.name == "Plastic Deform"


# ---- live preview: pump() writes each iterate into the shape key (the modal Solve) ----------


def _stub_solver(monkeypatch, offsets, finish=True):
    """A solve that reports one iterate per offset (vertices + offset), waiting for the test to
    release each one (``gate``); ends cancelled if cancel is set, else with the last iterate."""
    gate = threading.Semaphore(0)

    def solve(vertices, triangles, landmarks, targets, fixed=(), settings=None, *,
              progress=None, cancel=None, warm_start=None, weights=None, protect=None):
        its, out = [], np.array(vertices)
        for i, off in enumerate(offsets):
            while not gate.acquire(timeout=0.001):
                if cancel.is_set():
                    break
            if cancel.is_set():
                break
            its.append(solver.Iteration(i, 1.0, 0.1, 0.1, 0.0, 0.0))
            out = np.array(vertices) + off
            progress(its[-1], out)
        cancelled = cancel.is_set() or not finish
        while not finish and not cancel.is_set():
            time.sleep(0.001)
        return solver.SolveResult(out, solver.PlasticState.identity(len(triangles)), its,
                                  not cancelled, cancelled, "stub", [], 0.0, 0.0, "python",
                                  settings, {})

    monkeypatch.setattr(solver, "solve", solve)
    monkeypatch.setattr(jobs, "use_process", lambda: False)
    return gate


def _pump_until(job, cond, timeout=5.0):
    end = time.perf_counter() + timeout
    while not cond():
        job.pump()
        assert time.perf_counter() < end
        time.sleep(0.002)


def _key(obj, name="Plastic Deform"):
    return data.key_coords(obj.data.shape_keys.key_blocks[name])


def test_preview_writes_iterates_then_result(monkeypatch):
    obj = u.make_sphere()
    _ready(obj)
    basis = data.base_coords(obj.data)
    gate = _stub_solver(monkeypatch, [0.1, 0.2, 0.3])
    job = jobs.start(obj, preview=True)
    for i, off in enumerate([0.1, 0.2]):
        gate.release()
        _pump_until(job, lambda: job.previewed == i + 1)
        assert [k.name for k in obj.data.shape_keys.key_blocks] == ["Basis", "Plastic Deform"]
        assert np.allclose(_key(obj), basis + off, atol=1e-6)
        assert obj.active_shape_key.name == "Plastic Deform" and obj.active_shape_key.value == 1.0
    gate.release()
    u.finish(job)
    assert job.state == "finished", job.message
    assert [k.name for k in obj.data.shape_keys.key_blocks] == ["Basis", "Plastic Deform"]
    assert np.allclose(_key(obj), basis + 0.3, atol=1e-6) and data.STATE in obj.data
    assert np.array_equal(data.base_coords(obj.data), basis)


def test_preview_new_key_per_solve_writes_one_key(monkeypatch):
    obj = u.make_sphere()
    _ready(obj)
    obj.plastic_deform.new_key = True
    gate = _stub_solver(monkeypatch, [0.1, 0.2])
    job = jobs.start(obj, preview=True)
    gate.release()
    _pump_until(job, lambda: job.previewed == 1)
    gate.release()
    u.finish(job)
    assert job.state == "finished" and job.previewed >= 1
    assert [k.name for k in obj.data.shape_keys.key_blocks] == ["Basis", "Plastic Deform"]
    assert job.key == "Plastic Deform"


def test_preview_without_flag_writes_nothing_until_done(monkeypatch):
    obj = u.make_sphere()
    _ready(obj)
    gate = _stub_solver(monkeypatch, [0.1, 0.2])
    job = jobs.start(obj)
    gate.release()
    _pump_until(job, lambda: len(job.history) == 1)
    assert obj.data.shape_keys is None and job.previewed == 0
    gate.release()
    u.finish(job)
    assert job.state == "finished"


@pytest.mark.parametrize("before", ["no keys", "own key", "new key per solve"])
def test_preview_cancel_restores_keys(monkeypatch, before):
    obj = u.make_sphere()
    _ready(obj)
    if before != "no keys":
        obj.shape_key_add(name="Basis", from_mix=False)
        smile = obj.shape_key_add(name="Smile", from_mix=False)
        smile.data[0].co.x += 0.25
        smile.value = 0.4
        mine = obj.shape_key_add(name="Plastic Deform", from_mix=False)
        mine.data[3].co.z += 0.5
        mine.value = 0.7
        mine.relative_key = smile
        obj.active_shape_key_index = 1
        obj.plastic_deform.new_key = before == "new key per solve"
    snapshot = None if obj.data.shape_keys is None else [
        (k.name, data.key_coords(k), k.value, k.relative_key.name) for k in obj.data.shape_keys.key_blocks]
    gate = _stub_solver(monkeypatch, [0.1, 0.2, 0.3])
    job = jobs.start(obj, preview=True)
    gate.release()
    gate.release()
    _pump_until(job, lambda: job.previewed >= 1 and len(job.history) == 2)
    assert obj.data.shape_keys is not None
    job.cancel.set()
    u.finish(job)
    assert job.state == "cancelled" and "unchanged" in job.message
    if snapshot is None:
        assert obj.data.shape_keys is None
    else:
        now = [(k.name, data.key_coords(k), k.value, k.relative_key.name)
               for k in obj.data.shape_keys.key_blocks]
        assert [n[0] for n in now] == [s[0] for s in snapshot]
        for (n, co, v, r), (n0, co0, v0, r0) in zip(now, snapshot):
            assert np.array_equal(co, co0) and abs(v - v0) < 1e-7 and r == r0, n
        assert obj.active_shape_key_index == 1
    assert data.STATE not in obj.data


def test_preview_stop_and_refused_restore(monkeypatch):
    obj = u.make_sphere()
    _ready(obj)
    gate = _stub_solver(monkeypatch, [0.1, 0.2])
    job = jobs.start(obj, preview=True)
    gate.release()
    _pump_until(job, lambda: job.previewed == 1)
    job.stop()  # file load / unregister path
    assert job.state == "cancelled" and obj.data.shape_keys is None
    job = jobs.start(obj, preview=True)
    gate.release()
    _pump_until(job, lambda: job.previewed == 1)
    basis = obj.data.shape_keys.reference_key  # the preview added it
    basis.data[7].co.x += 0.1  # the Basis is edited while solving: the result is refused
    edited = data.key_coords(basis)
    gate.release()
    u.finish(job)
    assert job.state == "refused" and "not written" in job.message
    keys = obj.data.shape_keys.key_blocks  # the preview key is gone, the edited Basis kept
    assert [k.name for k in keys] == ["Basis"] and np.array_equal(data.key_coords(keys[0]), edited)


def test_preview_real_solver_cancel_keeps_previous_result():
    obj = u.make_sphere()
    _ready(obj, max_iters=3)
    first = u.finish(jobs.start(obj))
    assert first.state == "finished"
    before = _key(obj)
    state = np.array(obj.data[data.STATE])
    top = data.landmark_empties(obj)[0] if not data.landmark_empties(obj)[0].plastic_landmark.anchor \
        else data.landmark_empties(obj)[1]
    top.location.x += 0.2
    obj.plastic_deform.max_iters = 40
    job = jobs.start(obj, preview=True)
    _pump_until(job, lambda: job.previewed >= 1 or job.done, timeout=120)
    if not job.done:
        assert len(job.history) >= 1
        job.cancel.set()
        u.finish(job)
    if job.state == "cancelled":
        assert np.array_equal(_key(obj), before) and np.array_equal(np.array(obj.data[data.STATE]), state)


def test_modal_preview_then_escape_restores(monkeypatch):
    """What invoke() starts (preview on): TIMER events show iterates, Esc puts the keys back."""
    obj = u.make_sphere()
    _ready(obj)
    basis = data.base_coords(obj.data)
    gate = _stub_solver(monkeypatch, [0.1, 0.2, 0.3])
    op = _Modal(jobs.start(obj, preview=True))
    gate.release()
    end = time.perf_counter() + 5
    while op.job.previewed == 0:
        assert op.event('TIMER') == {'PASS_THROUGH'} and time.perf_counter() < end
        time.sleep(0.002)
    assert np.allclose(_key(obj), basis + 0.1, atol=1e-6)
    assert op.event('ESC', 'PRESS') == {'RUNNING_MODAL'}
    while (state := op.event('TIMER')) == {'PASS_THROUGH'}:
        assert time.perf_counter() < end
        time.sleep(0.002)
    assert state == {'CANCELLED'} and obj.data.shape_keys is None
