"""Background solves: one worker thread per object, results handed back through a queue.

The worker never touches bpy. ``pump()`` runs on the main thread (the modal operator's timer
calls it; headless code and tests call it directly): it drains the queues, records progress and
writes finished results.
"""

import queue
import threading
import time

import bpy

from . import data

_jobs = {}  # object session_uid -> running Job
last = {}  # object session_uid -> (level, message) of the last finished job, for the panel


class Job:
    def __init__(self, problem):
        self.problem = problem
        self.queue = queue.Queue()
        self.cancel = threading.Event()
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
        def progress(iteration, _vertices):
            self.queue.put(("iteration", dict(iteration.as_dict(), elapsed=self.elapsed())))

        try:
            self.queue.put(("done", solve_problem(self.problem, progress, self.cancel)))
        except BaseException as err:  # handed to the main thread, which reports it
            self.queue.put(("error", err))

    def pump(self):
        """Apply what the worker sent so far (main thread only). Returns True once done."""
        while not self.done:
            try:
                kind, payload = self.queue.get_nowait()
            except queue.Empty:
                break
            if kind == "iteration":
                self.history.append(payload)
            elif kind == "done":
                self._finish(payload)
            else:
                obj = bpy.data.objects.get(self.problem.name)
                self._end("failed", 'ERROR', str(data.explain(obj, self.problem, payload)))
        return self.done

    def _finish(self, result):
        self.result = result
        p = self.problem
        if result.cancelled:
            self._end("cancelled", 'WARNING', f"Solve of '{p.name}' cancelled after "
                      f"{steps(result)} iterations; the mesh is unchanged.")
            return
        try:
            self.key = data.write(p, result)
        except data.PlasticError as err:
            self._end("refused", 'ERROR', str(err))
            return
        self._end("finished", 'INFO', summary(p, result, self.key))

    def _end(self, state, level, message):
        self.thread.join()
        self.state, self.level, self.message = state, level, message
        if _jobs.get(self.problem.uid) is self:
            del _jobs[self.problem.uid]
        last[self.problem.uid] = (level, message)

    def stop(self):
        """Cancel and wait for the worker; nothing is written."""
        self.cancel.set()
        self.thread.join()
        if not self.done:
            self._end("cancelled", 'WARNING', f"Solve of '{self.problem.name}' stopped.")


def solve_problem(problem, progress=None, cancel=None):
    """Run the solver on a gathered Problem (pure numpy; safe on any thread)."""
    from ..solver import solve

    p = problem
    return solve(p.vertices, p.triangles, p.landmarks, p.targets, fixed=p.fixed,
                 settings=p.settings, progress=progress, cancel=cancel,
                 warm_start=p.warm_start, weights=p.weights)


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
    return _jobs.get(obj.session_uid) if obj is not None else None


def start(obj, **overrides):
    """Gather on the main thread, then solve ``obj`` in a worker thread. Returns the Job."""
    if running(obj):
        raise data.PlasticError(f"A solve is already running on '{obj.name}'.")
    job = Job(data.gather(obj, **overrides))
    _jobs[job.problem.uid] = job
    job.thread.start()
    return job


def pump():
    """Pump every running job (main thread). Returns the jobs that finished in this call."""
    return [job for job in list(_jobs.values()) if job.pump()]


def stop_all():
    for job in list(_jobs.values()):
        job.stop()


@bpy.app.handlers.persistent
def _on_load_pre(*_args):
    stop_all()  # the objects a worker solves are about to disappear


def register():
    bpy.app.handlers.load_pre.append(_on_load_pre)


def unregister():
    if _on_load_pre in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.remove(_on_load_pre)
    stop_all()
    last.clear()
