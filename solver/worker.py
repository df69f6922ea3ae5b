"""Solves in a child Python process that streams progress back and stays for the next solve.

Why a process: scipy's SuperLU preordering, numpy's sorts and libigl's factorizations hold the
GIL for up to seconds on a 20k-triangle mesh, and any thread of the parent (Blender's UI) waits
that long. In a child they only hold the child's GIL. The child keeps a :class:`~.reuse.Reuse`,
so the next solve on the same mesh (live mode, baking) skips the set-up and reuses factors.

Protocol (pickle frames). Parent to child on stdin: ``("solve", id, request)`` with the keyword
arguments of :func:`solve` (no ``progress``/``cancel``/``reuse``) plus ``preview``, and
``("cancel", id)``. Child to parent on its original stdout, per solve: ``("iteration",
Iteration.as_dict(), vertices or None)`` per Gauss-Newton iteration, then ``("done", SolveResult)``
or ``("error", exception)``. The child loads this package under the parent's module name (e.g.
``bl_ext.user_default.plastic_deform.solver``, with empty stand-ins for its parents, whose
``__init__`` would import bpy), so pickled results and errors are the parent's own classes. It
exits when its stdin closes (the parent is gone or done with it).
"""

import itertools
import os
import pickle
import queue
import subprocess
import sys
import threading

_BOOT = """\
import importlib.util, sys, types
path, name = sys.argv[1], sys.argv[2]
parts = name.split(".")
for i in range(1, len(parts)):  # empty parents: pickle imports the top-level package by name
    sys.modules.setdefault(".".join(parts[:i]), types.ModuleType(".".join(parts[:i])))
spec = importlib.util.spec_from_file_location(name, path + "/__init__.py", submodule_search_locations=[path])
sys.modules[name] = module = importlib.util.module_from_spec(spec)
spec.loader.exec_module(module)
importlib.import_module(name + ".worker").main()
"""


# glibc malloc: arrays from 32 MB up (a Newton step's per-element Hessians, a factor's workspace
# on a big mesh) are mapped and go back to the kernel when freed; smaller ones come from a heap
# that keeps up to 128 MB free for reuse. A heap that keeps everything fragments: the 86k
# armadillo peaked 0.7 GB higher with it, in no less time. Fixed values, not glibc's sliding
# threshold, so a solve's peak does not depend on what ran before it (other platforms ignore them).
# One arena: by default each thread of the element pool (shell.py) gets its own heap, and the
# memory one frees is not reused by the other; the 25k armadillo peaked 140 MB higher so.
ALLOCATOR_ENV = {"MALLOC_MMAP_THRESHOLD_": str(32 << 20), "MALLOC_TRIM_THRESHOLD_": str(128 << 20),
                 "MALLOC_ARENA_MAX": "1"}


class Child:
    """A solver process. :meth:`solve` streams one solve's messages; :meth:`cancel` asks the
    running solve to stop (it then ends with a cancelled result, the child stays usable);
    :meth:`kill` ends the child at once. One solve at a time. The child sees the parent's
    ``sys.path`` (Blender adds the extension's wheels there at run time)."""

    def __init__(self, python=None):
        package = __name__.rpartition(".")[0]
        env = dict(ALLOCATOR_ENV, **os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
        self.proc = subprocess.Popen(
            [python or sys.executable, "-c", _BOOT, os.path.dirname(os.path.abspath(__file__)), package],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        self._ids = itertools.count()
        self._current = None
        self._lock = threading.Lock()  # solve() and cancel() may write from different threads
        self.exit_code = None

    @property
    def alive(self):
        return self.proc.poll() is None

    def _send(self, *frame):
        with self._lock:
            pickle.dump(frame, self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self.proc.stdin.flush()

    def solve(self, request):
        """Start a solve and yield its messages up to the final one; a killed or crashed child
        just ends them (``alive`` is then False)."""
        self._current = next(self._ids)
        try:
            self._send("solve", self._current, request)
        except OSError:
            self.close()
            return
        while True:
            try:
                message = pickle.load(self.proc.stdout)
            except (EOFError, OSError, pickle.UnpicklingError):
                self.close()
                return
            yield message
            if message[0] != "iteration":
                self._current = None
                return

    def cancel(self):
        """Ask the running solve to stop at its next check (thread-safe)."""
        current = self._current
        if current is not None and self.alive:
            try:
                self._send("cancel", current)
            except OSError:
                pass

    def kill(self):
        """Stop the child now (thread-safe)."""
        if self.alive:
            self.proc.kill()

    def close(self):
        """Let the child exit (it ends on stdin EOF) and reap it."""
        for stream in (self.proc.stdin, self.proc.stdout):
            try:
                stream.close()
            except OSError:
                pass
        try:
            self.exit_code = self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.exit_code = self.proc.wait()


def main():
    """The child's side (run by ``_BOOT``): solve requests one after the other."""
    from .api import solve
    from .reuse import Reuse

    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # stray prints (ours or C libraries') must not corrupt the message stream
    requests, cancels = queue.Queue(), {}
    threading.Thread(target=_read, args=(requests, cancels), daemon=True).start()
    reuse = Reuse()

    def send(*message):
        pickle.dump(message, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()

    while True:
        ident, request = requests.get()
        preview = request.pop("preview", False)

        def progress(iteration, vertices):
            send("iteration", iteration.as_dict(), vertices if preview else None)

        try:
            send("done", solve(progress=progress, cancel=cancels[ident], reuse=reuse, **request))
        except Exception as err:  # handed to the parent, which reports it
            try:
                send("error", err)
            except (pickle.PicklingError, TypeError, AttributeError):
                send("error", RuntimeError(f"{type(err).__name__}: {err}"))
        del cancels[ident]
        if requests.empty():  # the result is out and nothing waits: ready the next drag's pieces
            reuse.finish()


def _read(requests, cancels):
    """Read the parent's frames; exit when it closes our stdin (nobody wants results then)."""
    stdin = os.fdopen(os.dup(0), "rb")  # our own reader: sys.stdin's lock would block shutdown
    while True:
        try:
            kind, ident, *rest = pickle.load(stdin)
        except (EOFError, OSError, pickle.UnpicklingError):
            os._exit(0)
        if kind == "solve":
            cancels[ident] = threading.Event()
            requests.put((ident, rest[0]))
        elif ident in cancels:
            cancels[ident].set()
