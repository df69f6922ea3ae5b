"""Python API for pipelines: solve a mesh object from its landmark Empties, no operator context.

    import bpy
    from plastic_deform.operators import api   # installed extension: bl_ext.<repo>.plastic_deform

    result = api.solve(bpy.data.objects["Bunny"], max_iters=30, verbose=True)
    result.vertices          # (n, 3) deformed Basis coordinates, object space
    result.converged, result.landmark_error_diag100, result.iterations

Runs synchronously on the calling (main) thread. Unless ``write_key=False`` it writes the result
as a shape key (name from the object's panel settings; it becomes the active key) and keeps the
plastic state for the next solve. Keyword settings (any ``plastic_deform.solver.Settings`` field:
alpha, beta, thickness, max_iters, tolerance, backend, ...) override the panel's for this call.
Raises ``PlasticError`` with an artist-readable message on bad input; a cancelled solve returns
``result.cancelled == True`` and writes nothing.
"""

from .data import PlasticError, explain, gather, write
from .jobs import solve_problem

__all__ = ["solve", "run", "PlasticError"]


def solve(obj, *, write_key=True, verbose=False, progress=None, cancel=None, **settings):
    """Solve ``obj`` and return the solver's result. ``progress(iteration, vertices)`` is called
    once per solver iteration and ``cancel`` (threading.Event or callable) stops it early, as in
    ``plastic_deform.solver.solve``; ``verbose`` prints one line per iteration to stdout."""
    return run(obj, write_key=write_key, verbose=verbose, progress=progress, cancel=cancel,
               **settings)[1]


def run(obj, *, write_key=True, verbose=False, progress=None, cancel=None, **settings):
    """``solve`` that also returns the gathered Problem and the written key name:
    ``(problem, result, key or None)``."""
    from ..solver import SolverError

    try:
        problem = gather(obj, **settings)
    except SolverError as err:  # an unknown setting
        raise PlasticError(str(err)) from err

    def report(iteration, vertices):
        if verbose:
            print(progress_line(problem, iteration.as_dict()), flush=True)
        if progress is not None:
            progress(iteration, vertices)

    try:
        result = solve_problem(problem, report, cancel)
    except SolverError as err:
        raise explain(obj, problem, err) from err
    key = write(problem, result) if write_key and not result.cancelled else None
    return problem, result, key


def progress_line(problem, it):
    return (f"Plastic Deform '{problem.name}': iteration {it['index']}: objective "
            f"{it['objective']:.6g}, landmark error {problem.error_text(it['landmark_rms'])}, "
            f"{it['seconds']:.2f} s")
