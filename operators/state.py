"""The one owner of the add-on's runtime state: ``session``, a record per object (keyed by its
``session_uid``, which survives renames and undo) and the idle solver process.

A record holds what runs on the object and what the panel shows about it: the running solve
(``jobs.Job``), the Live bookkeeping (``live.Live``), the Bake Animation (``bake.Bake``), the
message of the last finished task, and ``switched`` (when Live was switched, until the next
``live.pump()`` acts on it). Records are read and written on the main thread only; the idle child is taken and
kept by worker threads, hence its lock. Nothing here is saved: the .blend holds the settings.
"""

import threading

from ..solver import worker


class Record:
    """Runtime state of one object."""

    def __init__(self):
        self.job = None  # the running jobs.Job
        self.live = None  # live.Live while Live follows the object
        self.bake = None  # the running bake.Bake
        self.message = ('INFO', "")  # (level, text) of the last finished task, for the panel
        self.switched = None  # time Live was switched on or off, until live.pump() acts on it

    @property
    def empty(self):
        return (self.job is None and self.live is None and self.bake is None
                and not self.message[1] and self.switched is None)


class Session:
    def __init__(self):
        self.records = {}  # object session_uid -> Record
        self._lock = threading.Lock()
        # The idle solver process of the most recently solved object: it holds that mesh's
        # set-up and factors (solver.reuse), so the object's next solve is faster. One at most.
        self._idle = None  # (session_uid, worker.Child) or None

    def get(self, uid):
        """The record of ``uid``, or None."""
        return self.records.get(uid)

    def of(self, obj):
        """The record of ``obj`` to read (a blank one when it has none, or for None)."""
        rec = self.records.get(obj.session_uid) if obj is not None else None
        return rec if rec is not None else Record()

    def record(self, uid):
        """The record of ``uid``, made on first use."""
        rec = self.records.get(uid)
        if rec is None:
            rec = self.records[uid] = Record()
        return rec

    def tidy(self, uid):
        """Forget ``uid``'s record once nothing is left in it."""
        rec = self.records.get(uid)
        if rec is not None and rec.empty:
            del self.records[uid]

    def each(self, what):
        """Every running ``what`` ("job", "live" or "bake") of all objects."""
        return [value for rec in list(self.records.values())
                if (value := getattr(rec, what)) is not None]

    def tell(self, uid, level, message):
        """Show ``message`` in the object's panel until the next task ends."""
        self.record(uid).message = (level, message)

    def take_child(self, uid):
        """The idle solver process of ``uid`` if it is alive, else a new one (any thread)."""
        with self._lock:
            idle = self._idle
            if idle is not None and idle[0] == uid:
                self._idle = None
            else:
                idle = None
        return idle[1] if idle is not None and idle[1].alive else worker.Child()

    def keep_child(self, uid, child):
        """Keep ``child`` for ``uid``'s next solve; the previous idle child is closed."""
        with self._lock:
            old, self._idle = self._idle, (uid, child)
        if old is not None and old[1] is not child:
            old[1].close()

    def close_child(self):
        with self._lock:
            old, self._idle = self._idle, None
        if old is not None:
            old[1].close()

    def clear(self):
        """Forget every record (a file loads or the add-on goes: their objects are gone)."""
        self.records.clear()


session = Session()
