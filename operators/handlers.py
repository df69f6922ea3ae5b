"""The add-on's application handlers and timers, all in one table, registered in one place.

On file load everything running stops first (the bakes put their objects back while they
exist), then the session forgets its records; undo and redo cancel the running solves (their
results would land on a state the artist has left); after each depsgraph update a moved landmark's
mirror partner follows it (``mirror.follow``). Live adds its ``depsgraph_update_post``
handler itself, only while some object is live (``live._install``); ``stop_all`` removes it.
"""

import bpy

from . import bake, jobs, live, mirror
from .state import session


def stop_all(why):
    """Stop every solve, Live and bake, and the idle solver process; forget the records."""
    jobs.stop_all(why)
    live.stop_all()
    bake.stop_all()
    session.close_child()
    session.clear()


@bpy.app.handlers.persistent
def on_load_pre(*_args):
    stop_all("stopped: another file is loading")  # its objects are about to disappear


@bpy.app.handlers.persistent
def on_load_post(*_args):
    live.resume()


@bpy.app.handlers.persistent
def on_undo_pre(*_args):
    jobs.stop_all("cancelled by undo")


HANDLERS = (("load_pre", on_load_pre), ("load_post", on_load_post),
            ("undo_pre", on_undo_pre), ("redo_pre", on_undo_pre),
            ("depsgraph_update_post", mirror.follow))
TIMERS = (live.tick,)  # each registers itself while it has work (headless: never)


def register():
    for name, fn in HANDLERS:
        getattr(bpy.app.handlers, name).append(fn)


def unregister():
    for name, fn in HANDLERS:
        if fn in getattr(bpy.app.handlers, name):
            getattr(bpy.app.handlers, name).remove(fn)
    stop_all("stopped: the add-on was disabled")  # a bake put back may switch Live on: a tick
    for fn in TIMERS:
        if bpy.app.timers.is_registered(fn):
            bpy.app.timers.unregister(fn)
