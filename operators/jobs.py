"""Background solves: one worker thread per object, results handed back through a queue.

The worker never touches bpy. By default it only relays a child process that runs the solver
(``solver.worker``; preference *Solve in a Separate Process*): long C calls then hold the child's
GIL, never Blender's. Cancel asks the child to stop and kills it after ``CANCEL_GRACE``; a child
that stopped in time stays idle for the object's next solve with its caches. ``state.session``
keeps each object's running Job, its last message and the idle child. ``pump()`` runs on the
main thread (the modal operator's timer calls it; headless code and tests call it directly): it
drains the queues, records progress and writes finished results. With ``preview=True`` (the
modal Solve) it also writes the newest iterate into the result shape key, so the viewport shows
the solve converging; a solve that does not finish (cancel, failure, refused result) puts the
keys back as they were.
"""

import os
import queue
import sys
import threading
import time

from . import data, prefs
from .state import session

CANCEL_GRACE = 0.25  # seconds a cancelled child may take to stop by itself (keeping its caches)


class Job:
    def __init__(self, problem, preview=False):
        self.problem = problem
        self.preview = preview  # write intermediate iterates into the shape key (pump())
        self._snapshot = None  # shape keys before the first preview write
        self.previewed = 0  # iterates written so far
        self.queue = queue.Queue()
        self.cancel = _Cancel()
        self.in_process = use_process()  # else the solver runs in the worker thread itself
        self.child = None  # the solver.worker.Child solving this job
        self._killer = None  # kills the child if it does not stop in time after a cancel
        self.history = []  # iteration dicts, in order, with "elapsed" added
        self.state = "running"  # then "finished", "cancelled", "refused" or "failed"
        self.level, self.message = 'INFO', ""
        self.result = None  # kept even when it could not be written
        self.key = None
        self.started = time.perf_counter()
        self.thread = threading.Thread(target=self._work, name=f"plastic_deform {problem.name}",
                                       daemon=True)

    @property
    def done(self):
        return self.state != "running"

    def elapsed(self):
        return time.perf_counter() - self.started

    def _work(self):
        try:
            if self.in_process:
                self._relay()
            else:
                self.queue.put(("done", solve_problem(self.problem, self._progress, self.cancel)))
        except BaseException as err:  # handed to the main thread, which reports it
            self.queue.put(("error", err))

    def _progress(self, iteration, vertices):
        self.queue.put(("iteration", dict(iteration.as_dict(), elapsed=self.elapsed()),
                        vertices if self.preview else None))

    def _relay(self):
        """Hand the problem to this object's solver process and pass its messages on. Cancel
        asks the child to stop and kills it if it has not within ``CANCEL_GRACE`` seconds."""
        self.child = child = session.take_child(self.problem.uid)
        self.cancel.on_set = self._stop_child
        if self.cancel.is_set():
            self._stop_child()
        for kind, payload, *rest in child.solve(dict(solve_arguments(self.problem), preview=self.preview)):
            if kind == "iteration":
                self.queue.put(("iteration", dict(payload, elapsed=self.elapsed()), rest[0]))
            else:
                if self._killer is not None:
                    self._killer.cancel()
                session.keep_child(self.problem.uid, child)
                self.queue.put((kind, payload))
                return
        if self.cancel.is_set():
            self.queue.put(("done", None))  # killed: no result, nothing to write
        else:
            raise RuntimeError(f"The solver process ended unexpectedly (exit code {child.exit_code}).")

    def _stop_child(self):
        self.child.cancel()
        self._killer = threading.Timer(CANCEL_GRACE, self.child.kill)
        self._killer.daemon = True
        self._killer.start()

    def pump(self):
        """Apply what the worker sent so far (main thread only). Returns True once done."""
        newest = None
        while not self.done:
            try:
                kind, payload, *rest = self.queue.get_nowait()
            except queue.Empty:
                break
            if kind == "iteration":
                self.history.append(payload)
                newest = rest[0] if rest[0] is not None else newest
            elif kind == "done":
                self._finish(payload)
            else:
                obj = data.object_of(self.problem.uid, self.problem.name)
                self._end("failed", 'ERROR', str(data.explain(obj, self.problem, payload)))
        if newest is not None and not self.done:
            self._show(newest)
        return self.done

    def _show(self, vertices):
        """Write an intermediate iterate into the result key (skipped while the object cannot
        take it: renamed, deleted, in Edit Mode or edited -- the result will be refused)."""
        try:
            obj = data.find(self.problem)
        except data.PlasticError:
            return
        if self._snapshot is None:
            p = self.problem
            self._snapshot = data.KeySnapshot(obj, None if p.new_key else p.key_name)
        key = data.write_key(self.problem, vertices, self._snapshot.key_name, obj)
        self._snapshot.key_name = key.name
        self.previewed += 1

    def _restore(self):
        """Put the shape keys back as they were before the first preview write."""
        snap, self._snapshot = self._snapshot, None
        if snap is None:
            return
        obj = data.object_of(self.problem.uid, self.problem.name)
        if obj is not None and obj.type == 'MESH' and not obj.data.is_editmode:
            snap.restore(obj)

    def _finish(self, result):
        self.result = result
        p = self.problem
        if result is None or result.cancelled:
            done = self.history[-1]["index"] if self.history else 0
            self._end("cancelled", 'WARNING', f"Solve of '{p.name}' cancelled after "
                      f"{done} iterations; the mesh is unchanged.")
            return
        try:
            self.key = data.write(p, result, self._snapshot.key_name if self._snapshot else None)
            self._snapshot = None
        except data.PlasticError as err:
            self._end("refused", 'ERROR', str(err))
            return
        self._end("finished", 'INFO', summary(p, result, self.key))

    def _end(self, state, level, message):
        self.thread.join()
        self._restore()  # a finished job has written its result and dropped the snapshot
        self.state, self.level, self.message = state, level, message
        rec = session.record(self.problem.uid)
        if rec.job is self:
            rec.job = None
        session.tell(self.problem.uid, level, message)

    def stop(self, why="stopped"):
        """Cancel and wait for the worker; nothing is written."""
        self.cancel.set()
        self.thread.join()
        if not self.done:
            self._end("cancelled", 'WARNING', f"Solve of '{self.problem.name}' {why}; the mesh "
                      "is unchanged.")


class _Cancel(threading.Event):
    """The job's cancel flag; setting it also runs ``on_set`` (stops the child process)."""

    on_set = None

    def set(self):
        super().set()
        if self.on_set is not None:
            self.on_set()


def use_process():
    """Solve in a child process unless the preferences say otherwise (default: yes) or this
    Python cannot start one (``sys.executable`` is not a Python interpreter)."""
    settings = prefs.preferences()
    python = os.path.basename(sys.executable or "").lower()
    return (settings is None or settings.solve_in_process) and python.startswith("python")


def solve_arguments(problem):
    """The keyword arguments of ``solver.solve`` for a gathered Problem."""
    p = problem
    return dict(vertices=p.vertices, triangles=p.triangles, landmarks=p.landmarks,
                targets=p.targets, fixed=p.fixed, settings=p.settings,
                warm_start=p.warm_start, weights=p.weights, protect=p.protect)


def solve_problem(problem, progress=None, cancel=None):
    """Run the solver on a gathered Problem in this process (pure numpy; safe on any thread)."""
    from .. import solver

    return solver.solve(progress=progress, cancel=cancel, **solve_arguments(problem))


def steps(result):
    """Gauss-Newton iterations taken (the history starts with index 0, the starting state)."""
    return result.iterations[-1].index if result.iterations else 0


def summary(problem, result, key):
    err = getattr(result, "landmark_error_diag100", None)
    text = f"'{problem.name}': wrote shape key '{key}' after {steps(result)} iterations"
    if err is not None:
        text += f", landmark error {err * problem.diag * problem.scale / 100.0:.4g} ({err:.2f}% of size)"
    text += f", {result.total_seconds:.1f} s"
    if not result.converged:
        text += " (iteration limit reached)"
    notes = list(getattr(result, "messages", ()) or ())
    return text + "." + "".join(f" {m}" for m in notes)


def running(obj):
    return session.of(obj).job


def start(obj, preview=False, new_key=None, **overrides):
    """Gather on the main thread, then solve ``obj`` in a worker thread. Returns the Job.
    ``preview``: pump() writes each iterate into the result shape key while solving;
    ``new_key`` overrides the panel's *New Key per Solve*; ``overrides``: solver settings."""
    if running(obj):
        raise data.PlasticError(f"A solve is already running on '{obj.name}'.")
    problem = data.gather(obj, **overrides)
    if new_key is not None:
        problem.new_key = new_key
    job = Job(problem, preview)
    session.record(problem.uid).job = job
    job.thread.start()
    return job


def pump():
    """Pump every running job (main thread). Returns the jobs that finished in this call."""
    return [job for job in session.each("job") if job.pump()]


def stop_all(why="stopped"):
    for job in session.each("job"):
        job.stop(why)
