"""Live mode: re-solve a mesh whenever one of its landmark Empties moves.

A per-object toggle (``plastic_deform.live``). While any object is live, a
``depsgraph_update_post`` handler compares each live object's landmark *signature* (the Empties'
world matrices, bindings, anchor flags and weights, and the object's own matrix) with the one of
its last solve; nothing else is read, and without live objects the handler is not installed.
A change is debounced (``DEBOUNCE`` seconds since the last change), then a solve is started in the
background, warm-started from the last plastic state and shape (see ``data.saved_state``), with
its iterates previewed in the shape key. A change during a solve cancels it; the next solve starts
from the newest targets once the cancelled worker has returned (never two solves on one object).

Switching Live only marks the object (``switched``, the property's update); ``pump()`` does the
rest: it follows or drops the marked objects, debounces, starts and cancels the solves and drives
their jobs (which write the results). ``tick`` -- a timer, while something is pending or running
and a window exists -- calls it and redraws. Headless (no timers) call ``on_depsgraph_update``
and ``pump()`` directly. The handler is dropped on file load (``stop_all``) and re-installed
(``resume``, on load_post) when the loaded file has live objects; the add-on's handler table
(``operators.handlers``) calls both.
"""

import time

import bpy
import numpy as np

from . import data, jobs
from .common import redraw
from .state import session

DEBOUNCE = 0.3  # seconds without landmark changes before a live solve starts
INTERVAL = 0.05  # timer period while something is pending or running


def now():
    return time.perf_counter()


class Live:
    """Bookkeeping of one live object (``live`` of its ``state.session`` record)."""

    def __init__(self, obj):
        self.name, self.uid = obj.name, obj.session_uid
        self.solved = None  # signature the current/last job was started with
        self.pending = None  # (signature, time of the last change) not yet solved
        self.job = None  # this object's live job, if one is running or unpumped
        self.restarts = 0  # solves cancelled because the landmarks moved again
        self.off = False  # live was switched off: only collecting the cancelled job
        self.last_result = None  # solver result of the last finished live solve


def signature(obj):
    """Everything about ``obj``'s landmarks that changes its targets (cheap: a few matrices)."""
    empties = data.landmark_empties(obj)
    rows = [np.array(obj.matrix_world, np.float64).ravel()]
    for e in empties:
        lm = e.plastic_landmark
        rows.append(np.array(e.matrix_world, np.float64).ravel())
        rows.append(np.array([lm.vertex, lm.face, *lm.barycentric, lm.anchor, lm.weight], np.float64))
    return tuple(np.concatenate(rows).tolist()), tuple(e.name for e in empties)


def tracking(obj):
    """The Live bookkeeping of ``obj``, or None."""
    return session.of(obj).live


def _object(live):
    obj = data.object_of(live.uid, live.name)
    if obj is not None:
        live.name = obj.name
    return obj


def check(obj, live, t=None):
    """Note a landmark change of live ``obj`` at time ``t`` (default: now; the handler's work
    for one object). Returns True when its targets differ from the ones last solved or
    pending."""
    sig = signature(obj)
    newest = live.pending[0] if live.pending else live.solved
    if sig == newest:
        return False
    live.pending = (sig, now() if t is None else t)
    _wake()
    return True


def on_depsgraph_update(_scene=None, _depsgraph=None):
    """depsgraph_update_post: installed only while some object is live."""
    for live in session.each("live"):
        if live.off:
            continue
        obj = _object(live)
        if obj is None or obj.type != 'MESH' or not obj.plastic_deform.live:
            _drop(live.uid)
            continue
        check(obj, live)


def switched(obj):
    """``MeshSettings.live`` update: the next ``pump()`` follows or drops ``obj`` (the
    debounce counts from now)."""
    session.record(obj.session_uid).switched = now()
    _wake()


def pump(t=None):
    """Follow or drop the objects whose Live was switched, debounce, start/cancel/restart live
    solves and drive their jobs (main thread). Returns True while anything is pending or
    running."""
    t = now() if t is None else t
    for uid, rec in list(session.records.items()):
        if rec.switched is not None:
            switched, rec.switched = rec.switched, None
            obj = data.object_of(uid)
            if obj is not None and obj.type == 'MESH' and obj.plastic_deform.live:
                _follow(obj, switched)
            else:
                _drop(uid)
            session.tidy(uid)
    busy = False
    for live in session.each("live"):
        job = live.job
        if job is not None and job.pump():
            if job.state == "finished":
                live.last_result = job.result
            live.job = job = None
        if live.off:
            if job is None:
                _forget(live.uid)
            busy = busy or job is not None
            continue
        obj = _object(live)
        if obj is None:
            if job is None:
                _forget(live.uid)
            continue
        if live.pending is not None:
            sig, changed = live.pending
            if t - changed < DEBOUNCE:
                busy = True
                continue
            if job is not None:  # the landmarks moved during this solve: stop it, restart after
                if not job.cancel.is_set():
                    job.cancel.set()
                    live.restarts += 1
            elif jobs.running(obj) is None:  # else a manual Solve is in flight: wait for it
                live.pending = None
                live.solved = sig
                _start(obj, live)
        busy = busy or live.job is not None or live.pending is not None
    return busy


def _start(obj, live):
    try:
        # Every live solve overwrites the same key (New Key per Solve would add one per drag).
        live.job = jobs.start(obj, preview=True, new_key=False)
    except data.PlasticError as err:  # e.g. in Edit Mode, no landmarks: shown in the panel
        session.tell(obj.session_uid, 'ERROR', str(err))


def tick():
    """The timer: ``pump()`` and redraw (the panel's progress; the mesh redraws from its own
    update) until nothing is pending or running."""
    busy = pump()
    redraw()
    return INTERVAL if busy else None


def _wake():
    if not bpy.app.background and not bpy.app.timers.is_registered(tick):
        bpy.app.timers.register(tick, first_interval=INTERVAL)  # headless: pump() is called


def _install():
    handlers = bpy.app.handlers.depsgraph_update_post
    if on_depsgraph_update not in handlers:
        handlers.append(on_depsgraph_update)


def _uninstall():
    handlers = bpy.app.handlers.depsgraph_update_post
    while on_depsgraph_update in handlers:
        handlers.remove(on_depsgraph_update)


def _follow(obj, t):
    """Make ``obj`` live (switched at time ``t``); it solves once for its current landmarks
    (after the debounce)."""
    rec = session.record(obj.session_uid)
    live = rec.live
    if live is None:
        live = rec.live = Live(obj)
    elif live.off:  # switched back on before its cancelled solve was collected
        live.off, live.solved = False, None
    _install()
    check(obj, live, t)


def _drop(uid, wait=False):
    """Stop following ``uid``. A running solve is cancelled; ``pump()`` collects it (or, with
    ``wait``, it is joined here: file load, unregister)."""
    rec = session.get(uid)
    live = rec.live if rec is not None else None
    if live is None:
        return
    live.off, live.pending = True, None
    if live.job is not None and not live.job.done:
        live.job.cancel.set()
        if wait:
            live.job.stop()
    if wait or live.job is None or live.job.done:
        _forget(uid)
    else:
        _wake()
    if all(other.off for other in session.each("live")):
        _uninstall()


def _forget(uid):
    session.record(uid).live = None
    session.tidy(uid)


def stop_all():
    """Stop following every object, joining their solves (file load, unregister)."""
    for live in session.each("live"):
        _drop(live.uid, wait=True)
    _uninstall()


def resume():
    """Follow the live objects of a file just loaded (load_post): it holds their results."""
    for obj in bpy.data.objects:
        if obj.type == 'MESH' and obj.plastic_deform.live:
            live = session.record(obj.session_uid).live = Live(obj)
            live.solved = signature(obj)
    if session.each("live"):
        _install()
