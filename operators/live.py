"""Live mode: re-solve a mesh whenever one of its landmark Empties moves.

A per-object toggle (``plastic_deform.live``). While any object is live, a
``depsgraph_update_post`` handler compares each live object's landmark *signature* (the Empties'
world matrices, bindings, anchor flags and weights, and the object's own matrix) with the one of
its last solve; nothing else is read, and without live objects the handler is not installed.
A change is debounced (``DEBOUNCE`` seconds since the last change), then a solve is started in the
background, warm-started from the last plastic state and shape (see ``data.saved_state``), with
its iterates previewed in the shape key. A change during a solve cancels it; the next solve starts
from the newest targets once the cancelled worker has returned (never two solves on one object).

``pump()`` does the debouncing and drives the jobs; a timer calls it while something is pending
or running when a window exists. Headless (no timers) call ``on_depsgraph_update`` and ``pump()``
directly. The handler is dropped on file load (not persistent) and re-installed by ``load_post``
when the loaded file has live objects; ``unregister`` removes both.
"""

import time

import bpy
import numpy as np

from . import data, jobs

DEBOUNCE = 0.3  # seconds without landmark changes before a live solve starts
INTERVAL = 0.05  # timer period while something is pending or running


def now():
    return time.perf_counter()


class Live:
    """Bookkeeping of one live object (kept in ``_live`` by session_uid)."""

    def __init__(self, obj):
        self.name, self.uid = obj.name, obj.session_uid
        self.solved = None  # signature the current/last job was started with
        self.pending = None  # (signature, time of the last change) not yet solved
        self.job = None  # this object's live job, if one is running or unpumped
        self.restarts = 0  # solves cancelled because the landmarks moved again
        self.off = False  # live was switched off: only collecting the cancelled job
        self.last_result = None  # solver result of the last finished live solve


_live = {}  # session_uid -> Live
_timer = {"on": False}


def signature(obj):
    """Everything about ``obj``'s landmarks that changes its targets (cheap: a few matrices)."""
    empties = data.landmark_empties(obj)
    rows = [np.array(obj.matrix_world, np.float64).ravel()]
    for e in empties:
        lm = e.plastic_landmark
        rows.append(np.array(e.matrix_world, np.float64).ravel())
        rows.append(np.array([lm.vertex, lm.anchor, lm.weight], np.float64))
    return tuple(np.concatenate(rows).tolist()), tuple(e.name for e in empties)


def _object(state):
    obj = bpy.data.objects.get(state.name)
    if obj is None or obj.session_uid != state.uid:
        obj = next((o for o in bpy.data.objects if o.session_uid == state.uid), None)
        if obj is not None:
            state.name = obj.name
    return obj


def check(obj, state=None):
    """Note a landmark change of live ``obj`` (the handler's work for one object). Returns True
    when its targets differ from the ones last solved or pending."""
    state = state or _live.get(obj.session_uid)
    if state is None:
        return False
    sig = signature(obj)
    newest = state.pending[0] if state.pending else state.solved
    if sig == newest:
        return False
    state.pending = (sig, now())
    _ensure_timer()
    return True


def on_depsgraph_update(_scene=None, _depsgraph=None):
    """depsgraph_update_post: installed only while some object is live."""
    for uid, state in list(_live.items()):
        if state.off:
            continue
        obj = _object(state)
        if obj is None or obj.type != 'MESH' or not obj.plastic_deform.live:
            _drop(uid)
            continue
        check(obj, state)


def pump(t=None):
    """Debounce, start/cancel/restart live solves and drive their jobs (main thread).
    Returns True while anything is pending or running."""
    t = now() if t is None else t
    busy = False
    for uid, state in list(_live.items()):
        job = state.job
        if job is not None and job.pump():
            if job.state == "finished":
                state.last_result = job.result
            state.job = job = None
        if state.off:
            if job is None:
                _live.pop(uid, None)
            busy = busy or job is not None
            continue
        obj = _object(state)
        if obj is None:
            if job is None:
                _live.pop(uid, None)
            continue
        if state.pending is not None:
            sig, changed = state.pending
            if t - changed < DEBOUNCE:
                busy = True
                continue
            if job is not None:  # the landmarks moved during this solve: stop it, restart after
                if not job.cancel.is_set():
                    job.cancel.set()
                    state.restarts += 1
            elif jobs.running(obj) is None:  # else a manual Solve is in flight: wait for it
                state.pending = None
                state.solved = sig
                _start(obj, state)
        busy = busy or state.job is not None or state.pending is not None
    return busy


def _start(obj, state):
    try:
        # Every live solve overwrites the same key (New Key per Solve would add one per drag).
        state.job = jobs.start(obj, preview=True, new_key=False)
    except data.PlasticError as err:  # e.g. in Edit Mode, no landmarks: shown in the panel
        jobs.last[obj.session_uid] = ('ERROR', str(err))


def _tick():
    busy = pump()
    wm = getattr(bpy.context, "window_manager", None)
    for window in (wm.windows if wm else ()):
        for area in window.screen.areas:
            if area.type == 'VIEW_3D':
                area.tag_redraw()  # the panel's progress; the mesh redraws from its own update
    if not busy:
        _timer["on"] = False
        return None
    return INTERVAL


def _ensure_timer():
    if bpy.app.background or _timer["on"]:
        return  # headless: no timers fire, pump() is called directly
    _timer["on"] = True
    bpy.app.timers.register(_tick, first_interval=INTERVAL)


def _install():
    handlers = bpy.app.handlers.depsgraph_update_post
    if on_depsgraph_update not in handlers:
        handlers.append(on_depsgraph_update)


def _uninstall():
    handlers = bpy.app.handlers.depsgraph_update_post
    while on_depsgraph_update in handlers:
        handlers.remove(on_depsgraph_update)


def enable(obj):
    """Make ``obj`` live; it solves once for its current landmarks (after the debounce)."""
    state = _live.get(obj.session_uid)
    if state is None or state.off:
        state = _live[obj.session_uid] = Live(obj)
    _install()
    check(obj, state)
    return state


def _drop(uid, wait=False):
    """Stop following ``uid``. A running solve is cancelled; ``pump()`` collects it (or, with
    ``wait``, it is joined here: file load, unregister)."""
    state = _live.get(uid)
    if state is None:
        return
    state.off, state.pending = True, None
    if state.job is not None and not state.job.done:
        state.job.cancel.set()
        if wait:
            state.job.stop()
    if wait or state.job is None or state.job.done:
        _live.pop(uid, None)
    else:
        _ensure_timer()
    if not any(not s.off for s in _live.values()):
        _uninstall()


def disable(obj):
    _drop(obj.session_uid)


def update_live(self, context):
    """``MeshSettings.live`` update callback."""
    obj = self.id_data
    if self.live:
        enable(obj)
    else:
        disable(obj)


def state(obj):
    return _live.get(obj.session_uid) if obj is not None else None


def _stop_all():
    for uid in list(_live):
        _drop(uid, wait=True)
    _live.clear()
    _uninstall()


@bpy.app.handlers.persistent
def _on_load_pre(*_args):
    _stop_all()


@bpy.app.handlers.persistent
def _on_load_post(*_args):
    for obj in bpy.data.objects:
        if obj.type == 'MESH' and obj.plastic_deform.live:
            state = _live[obj.session_uid] = Live(obj)
            state.solved = signature(obj)  # the file holds the result of these targets
    if _live:
        _install()


def register():
    bpy.app.handlers.load_pre.append(_on_load_pre)
    bpy.app.handlers.load_post.append(_on_load_post)


def unregister():
    for handlers, fn in ((bpy.app.handlers.load_pre, _on_load_pre),
                         (bpy.app.handlers.load_post, _on_load_post)):
        if fn in handlers:
            handlers.remove(fn)
    _stop_all()
    if _timer["on"] and bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)
    _timer["on"] = False
