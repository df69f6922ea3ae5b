"""One :func:`solve` in a child Python process, streaming its progress back to the parent.

Why a process: scipy's SuperLU preordering, numpy's sorts and libigl's factorizations hold the
GIL for up to seconds on a 20k-triangle mesh, and any thread of the parent (Blender's UI) waits
that long. In a child they only hold the child's GIL, and cancelling is killing the child.

Protocol (pickle frames): the parent writes one request dict (``solve`` keyword arguments plus
``preview``) to the child's stdin and keeps stdin open; the child answers on its original stdout
with ``("iteration", Iteration.as_dict(), vertices or None)`` per Gauss-Newton iteration, then
``("done", SolveResult)`` or ``("error", exception)``. The child loads this package under the
parent's module name (e.g. ``bl_ext.user_default.plastic_deform.solver``, with empty stand-ins
for its parents, whose ``__init__`` would import bpy), so pickled results and errors are the
parent's own classes. It exits when
its stdin closes (the parent is gone).
"""

import os
import pickle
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


class Child:
    """A solve running in a child process: iterate :meth:`messages`, :meth:`kill` to cancel.

    ``request``: keyword arguments of :func:`solve` (no ``progress``/``cancel``) and ``preview``
    (send each iterate's vertices). The child sees the parent's ``sys.path`` (Blender adds the
    extension's wheels there at run time)."""

    def __init__(self, request, python=None):
        package = __name__.rpartition(".")[0]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
        self.proc = subprocess.Popen(
            [python or sys.executable, "-c", _BOOT, os.path.dirname(os.path.abspath(__file__)), package],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        pickle.dump(request, self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
        self.proc.stdin.flush()

    def messages(self):
        """Yield the child's messages until it ends; a killed or crashed child just ends
        (``exit_code`` then tells which)."""
        while True:
            try:
                message = pickle.load(self.proc.stdout)
            except (EOFError, OSError, pickle.UnpicklingError):
                break
            yield message
            if message[0] != "iteration":
                break
        self.close()

    def kill(self):
        """Stop the child now (thread-safe; a finished child is left alone)."""
        if self.proc.poll() is None:
            self.proc.kill()

    def close(self):
        for stream in (self.proc.stdin, self.proc.stdout):
            try:
                stream.close()
            except OSError:
                pass
        self.exit_code = self.proc.wait()


def main():
    """The child's side (run by ``_BOOT``)."""
    from .api import solve

    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # stray prints (ours or C libraries') must not corrupt the message stream
    request = pickle.load(sys.stdin.buffer)  # the parent writes nothing after it
    preview = request.pop("preview", False)
    threading.Thread(target=_exit_on_eof, daemon=True).start()

    def send(*message):
        pickle.dump(message, out, protocol=pickle.HIGHEST_PROTOCOL)
        out.flush()

    def progress(iteration, vertices):
        send("iteration", iteration.as_dict(), vertices if preview else None)

    try:
        send("done", solve(progress=progress, **request))
    except Exception as err:  # handed to the parent, which reports it
        try:
            send("error", err)
        except (pickle.PicklingError, TypeError, AttributeError):
            send("error", RuntimeError(f"{type(err).__name__}: {err}"))
    out.close()


def _exit_on_eof():
    while os.read(0, 4096):  # unbuffered: a buffered reader's lock would block shutdown
        pass
    os._exit(1)  # the parent closed our stdin or died: nobody wants the result
