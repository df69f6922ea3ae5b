"""Command line: ``python -m plastic_deform.solver solve MESH LANDMARKS.json -o OUT.obj``.

Contract (docs/design.md §10)::

    python -m plastic_deform.solver solve MESH LANDMARKS.json -o OUT.obj [--report REPORT.json]
        [--mode edit|grow] [--falloff R] [--backend auto|python|igl] [--alpha A] [--beta B]
        [--thickness H] [--max-iters N] [--quiet]

- ``MESH``: OBJ or OFF; polygons are fan-triangulated for the solve, and ``OUT`` (OBJ, or OFF if
  it ends in ``.off``) gets the deformed vertices, in the input order, with the input's polygons.
- ``LANDMARKS.json``: ``{"landmarks": [{"vertex": 12, "target": [x, y, z]}, ...],
  "fixed": [0, 1, 2], "protect": [[vertex, weight], ...], "settings": {"mode": "grow", ...}}``.
  ``fixed``, ``protect`` (weights in [0, 1] that keep a region's plastic state at the input) and
  ``settings`` are optional; a landmark may carry ``"weight"``. A landmark anywhere on the
  surface is ``{"face": f, "barycentric": [w0, w1, w2], "target": [x, y, z]}``: the point
  ``Σ w_i`` of triangle ``f``'s corners (w ≥ 0, Σ w = 1 within 1e-6), ``f`` counting the
  triangles of the fan-triangulated mesh (the faces themselves on a triangle mesh). Setting names must be fields of
  :class:`plastic_deform.solver.Settings` (unknown names are an error); command-line flags
  override the JSON settings. Unknown keys elsewhere only draw a warning.
- ``--report``: JSON with ``iterations`` (index, objective, landmark_rms, landmark_max, step,
  seconds), ``landmark_error_diag100``, ``total_seconds``, ``backend``, ``converged``,
  ``cancelled``, plus ``stop_reason``, ``messages``, ``settings``, ``mesh``, ``landmarks_file``,
  ``n_vertices``, ``n_triangles``, ``n_polygons``.
- Progress: one line per Gauss-Newton iteration on stderr (``--quiet`` silences it).
- Exit status: 0 on success; 2 with one line ``error: <message>`` on stderr for bad input
  (nothing is written). Outputs are written only after a successful solve, each to a temporary
  file that is then renamed into place.
- Ctrl-C during the solve cancels it: the solver stops at the best iterate so far, which is
  written (report ``"cancelled": true``), and the exit status is 130. A second Ctrl-C aborts at
  once without writing anything (exit 130).
"""

import argparse
import dataclasses
import json
import math
import contextlib
import os
import signal
import sys
import tempfile
import threading

import numpy as np

from .api import Settings, solve
from .errors import SolverError
from .mesh import check_landmarks, read_mesh, triangulate, write_obj, write_off

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130

# command-line flag -> Settings field
FLAG_SETTINGS = {
    "mode": "mode",
    "falloff": "falloff",
    "alpha": "alpha",
    "beta": "beta",
    "thickness": "thickness",
    "max_iters": "max_iters",
    "backend": "backend",
}


class InputError(ValueError):
    """Bad command-line input (files, JSON structure, settings)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage + message otherwise)
        self.exit(EXIT_BAD_INPUT, f"error: {message} (see --help)\n")


def build_parser():
    parser = _Parser(
        prog="python -m plastic_deform.solver",
        description="Large-strain surface modeling with plasticity (Wen, Wang, Barbič).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    p = sub.add_parser(
        "solve",
        help="deform a mesh so that landmarks reach their targets",
        description="Deform MESH so that the landmarks of LANDMARKS.json reach their targets.",
    )
    p.add_argument("mesh", metavar="MESH", help="input mesh (.obj or .off)")
    p.add_argument("landmarks", metavar="LANDMARKS.json", help="landmarks, fixed vertices, settings")
    p.add_argument("-o", "--output", metavar="OUT.obj", required=True,
                   help="deformed mesh (same vertex order and faces as MESH; .obj or .off)")
    p.add_argument("--report", metavar="REPORT.json", help="write the iteration history as JSON")
    p.add_argument("--mode", choices=("edit", "grow"),
                   help="edit (default): change the shape only where the landmarks need it; "
                        "grow: let whole parts grow or shrink freely")
    p.add_argument("--falloff", type=float, metavar="R",
                   help="plastic change only within R (fraction of the bounding-box diagonal) "
                        "of the pulled landmarks; 0 = everywhere")
    p.add_argument("--backend", choices=("auto", "python", "igl"), help="linear-algebra backend")
    p.add_argument("--alpha", type=float, metavar="A", help="plastic smoothness weight (|L p|^2)")
    p.add_argument("--beta", type=float, metavar="B", help="plastic magnitude weight (|p - p0|^2)")
    p.add_argument("--thickness", type=float, metavar="H", help="shell thickness (bounding-box diagonal 1)")
    p.add_argument("--max-iters", type=int, metavar="N", dest="max_iters",
                   help="maximum number of Gauss-Newton iterations")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    return parser


# ---------------------------------------------------------------------------------------------
# landmarks JSON


def _is_int(x):
    return isinstance(x, int) and not isinstance(x, bool)


def _is_number(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def parse_landmarks(data, source="landmarks"):
    """Validate the structure of a landmarks JSON document.

    A landmark is ``{"vertex": i, "target": [x, y, z]}`` or a surface point ``{"face": f,
    "barycentric": [w0, w1, w2], "target": [x, y, z]}`` (``f`` indexes the triangles of the
    triangulated mesh); either may have a ``"weight"``. An entry of ``"fixed"`` (an anchor) is a
    vertex index or a surface point ``{"face": f, "barycentric": [w0, w1, w2]}``.

    Returns ``(landmarks list[int | (int, list[float])], targets list[list[float]], fixed
    list[int | (int, list[float])], weights
    list[float] or None, settings dict, protect list[[int, float]] or None, warnings
    list[str])``. Value checks (ranges, NaN, duplicates) are left to the solver
    (:func:`~plastic_deform.solver.mesh.check_landmarks`, :func:`~.locality.check_protect`).
    """
    warnings = []
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a JSON object with a \"landmarks\" list")
    known = {"landmarks", "fixed", "protect", "settings"}
    for key in data:
        if key not in known:
            warnings.append(f"{source}: ignoring unknown key {key!r}")
    if "landmarks" not in data:
        raise InputError(f"{source}: missing \"landmarks\" (a list of {{\"vertex\": i, \"target\": [x, y, z]}})")
    entries = data["landmarks"]
    if not isinstance(entries, list):
        raise InputError(f"{source}: \"landmarks\" must be a list, got {type(entries).__name__}")
    landmarks, targets, weights = [], [], []
    any_weight = False
    for i, entry in enumerate(entries):
        where = f"{source}: landmarks[{i}]"
        if not isinstance(entry, dict):
            raise InputError(f"{where}: expected an object {{\"vertex\": i, \"target\": [x, y, z]}}")
        surface = "face" in entry
        for key in entry:
            if key not in ("face", "barycentric", "target", "weight") if surface else \
                    key not in ("vertex", "target", "weight"):
                warnings.append(f"{where}: ignoring unknown key {key!r}")
        if surface and ("barycentric" not in entry or "target" not in entry):
            raise InputError(f"{where}: needs \"face\", \"barycentric\" and \"target\"")
        if not surface and ("vertex" not in entry or "target" not in entry):
            raise InputError(f"{where}: needs \"vertex\" and \"target\"")
        vertex, target = entry.get("vertex"), entry["target"]
        if surface:
            face, bary = entry["face"], entry["barycentric"]
            if not _is_int(face):
                raise InputError(f"{where}.face must be an integer triangle index, got {face!r}")
            if not (isinstance(bary, list) and len(bary) == 3 and all(_is_number(c) for c in bary)):
                raise InputError(f"{where}.barycentric must be a list of 3 numbers, got {json.dumps(bary)}")
            vertex = (face, [float(c) for c in bary])
        elif not _is_int(vertex):
            raise InputError(f"{where}.vertex must be an integer vertex index, got {vertex!r}")
        if not (isinstance(target, list) and len(target) == 3 and all(_is_number(c) for c in target)):
            raise InputError(f"{where}.target must be a list of 3 numbers, got {json.dumps(target)}")
        weight = entry.get("weight", 1.0)
        if "weight" in entry:
            any_weight = True
            if not _is_number(weight):
                raise InputError(f"{where}.weight must be a number, got {weight!r}")
        landmarks.append(vertex)
        targets.append([float(c) for c in target])
        weights.append(float(weight))
    fixed = data.get("fixed", [])
    if not isinstance(fixed, list):
        raise InputError(f"{source}: \"fixed\" must be a list of vertex indices and "
                         "{\"face\": f, \"barycentric\": [w0, w1, w2]} points")
    fixed = [_anchor(entry, f"{source}: fixed[{i}]", warnings) for i, entry in enumerate(fixed)]
    settings = data.get("settings", {})
    if not isinstance(settings, dict):
        raise InputError(f"{source}: \"settings\" must be an object, got {type(settings).__name__}")
    protect = data.get("protect")
    if protect is not None and not (isinstance(protect, list) and all(
            isinstance(e, list) and len(e) == 2 and _is_int(e[0]) and _is_number(e[1])
            for e in protect)):
        raise InputError(f"{source}: \"protect\" must be a list of [vertex, weight] pairs")
    return landmarks, targets, fixed, (weights if any_weight else None), settings, protect, warnings


def _anchor(entry, where, warnings):
    """An entry of ``"fixed"``: a vertex index, or ``(face, [w0, w1, w2])`` for a surface point."""
    if _is_int(entry):
        return entry
    if not (isinstance(entry, dict) and "face" in entry and "barycentric" in entry):
        raise InputError(f"{where}: expected a vertex index or {{\"face\": f, \"barycentric\": "
                         f"[w0, w1, w2]}}, got {json.dumps(entry)}")
    for key in entry:
        if key not in ("face", "barycentric"):
            warnings.append(f"{where}: ignoring unknown key {key!r}")
    face, bary = entry["face"], entry["barycentric"]
    if not _is_int(face):
        raise InputError(f"{where}.face must be an integer triangle index, got {face!r}")
    if not (isinstance(bary, list) and len(bary) == 3 and all(_is_number(c) for c in bary)):
        raise InputError(f"{where}.barycentric must be a list of 3 numbers, got {json.dumps(bary)}")
    return face, [float(c) for c in bary]


def load_landmarks(path):
    """Read and structurally validate a landmarks JSON file (see :func:`parse_landmarks`)."""
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as exc:
        raise InputError(f"{path}: cannot read landmarks: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}:{exc.lineno}:{exc.colno}: invalid JSON: {exc.msg}") from exc
    return parse_landmarks(data, os.fspath(path))


# ---------------------------------------------------------------------------------------------
# settings


def make_settings(json_settings, overrides):
    """:class:`~.api.Settings` from the JSON settings with the flags that are given on top;
    :class:`~.api.Settings` checks names and values (InputError with its message)."""
    values = dict(json_settings)
    values.update({FLAG_SETTINGS[flag]: value for flag, value in overrides.items() if value is not None})
    try:
        return Settings().replace(**values)
    except SolverError as exc:
        raise InputError(str(exc)) from exc


# ---------------------------------------------------------------------------------------------
# output


def _jsonable(obj):
    """Plain JSON types; non-finite floats become null (strict JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _jsonable(dataclasses.asdict(obj))
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return str(obj)


def _check_output_path(path, what):
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise InputError(f"{what} {path}: directory {directory} does not exist")
    if os.path.isdir(path):
        raise InputError(f"{what} {path} is a directory")


def _temp_beside(path):
    directory, name = os.path.split(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=directory)
    os.close(fd)
    return tmp


def write_outputs(out_path, vertices, polygons, report_path=None, report=None):
    """Write the mesh (and report) to temporary files beside them, then rename both into place."""
    temps = []
    try:
        tmp = _temp_beside(out_path)
        temps.append(tmp)
        writer = write_off if out_path.lower().endswith(".off") else write_obj
        writer(tmp, vertices, polygons)
        moves = [(tmp, out_path)]
        if report_path is not None:
            tmp = _temp_beside(report_path)
            temps.append(tmp)
            with open(tmp, "w", encoding="utf-8") as f:
                json.dump(_jsonable(report), f, indent=1, allow_nan=False)
                f.write("\n")
            moves.append((tmp, report_path))
        for src, dst in moves:
            os.replace(src, dst)
    finally:
        for tmp in temps:
            if os.path.exists(tmp):
                os.remove(tmp)


# ---------------------------------------------------------------------------------------------
# main


def _fmt(x, spec):
    try:
        return format(x, spec)
    except (TypeError, ValueError):
        return str(x)


def format_iteration(it):
    return (
        f"iter {_fmt(it.index, '3d')}  objective {_fmt(it.objective, '.6g')}  "
        f"landmark rms {_fmt(it.landmark_rms, '.4g')} max {_fmt(it.landmark_max, '.4g')}  "
        f"step {_fmt(it.step, '.3g')}  {_fmt(it.seconds, '.2f')} s"
    )


def _one_line(message):
    return " ".join(str(message).split())


def run_solve(args, err=sys.stderr):
    """The ``solve`` subcommand. Raises InputError / SolverError for bad input."""
    say = (lambda *a: None) if args.quiet else (lambda msg: print(msg, file=err, flush=True))
    out_path = os.fspath(args.output)
    if not out_path.lower().endswith((".obj", ".off")):
        raise InputError(f"output {out_path}: must end in .obj (or .off)")
    _check_output_path(out_path, "output")
    if args.report is not None:
        _check_output_path(args.report, "report")

    landmarks, targets, fixed, weights, json_settings, protect, warnings = load_landmarks(args.landmarks)
    for w in warnings:
        say(f"warning: {w}")
    vertices, polygons = read_mesh(args.mesh)
    triangles, _ = triangulate(polygons)
    referenced = np.zeros(len(vertices), dtype=bool)
    referenced[triangles.reshape(-1)] = True
    # Fail fast on landmark problems (solve() checks again, along with the mesh).
    check_landmarks(len(vertices), landmarks, targets, fixed, weights, referenced=referenced,
                    triangles=triangles)

    settings = make_settings(json_settings, {k: getattr(args, k) for k in FLAG_SETTINGS})
    header = [
        f"{args.mesh}: {len(vertices)} vertices, {len(triangles)} triangles"
        f"{f' ({len(polygons)} polygons)' if len(polygons) != len(triangles) else ''}; "
        f"{len(landmarks)} landmarks, {len(fixed)} fixed"
    ]

    def say_header():  # deferred, so that bad input found by solve() still prints one line only
        while header:
            say(header.pop())

    def progress(iteration, _vertices=None):
        say_header()
        say(format_iteration(iteration))

    cancel = threading.Event()
    kwargs = dict(fixed=fixed, settings=settings, progress=progress, cancel=cancel)
    if weights is not None:
        kwargs["weights"] = np.asarray(weights, dtype=np.float64)
    if protect is not None:
        kwargs["protect"] = protect
    with _interrupt_cancels(cancel, say):
        result = solve(
            vertices, triangles, landmarks,
            np.asarray(targets, dtype=np.float64).reshape(-1, 3), **kwargs,
        )
    say_header()
    for message in result.messages:
        say(f"note: {_one_line(message)}")

    new_vertices = np.asarray(result.vertices, dtype=np.float64)
    if new_vertices.shape != vertices.shape or not np.isfinite(new_vertices).all():
        raise SolverError(
            f"solver returned vertices of shape {new_vertices.shape}"
            f"{'' if new_vertices.shape != vertices.shape else ' with non-finite values'}; nothing written"
        )
    report = None
    if args.report is not None:
        report = dict(result.as_report())
        extra = {
            "mesh": os.fspath(args.mesh),
            "landmarks_file": os.fspath(args.landmarks),
            "n_vertices": len(vertices),
            "n_triangles": len(triangles),
            "n_polygons": len(polygons),
        }
        report.update(extra)
    write_outputs(out_path, new_vertices, polygons, args.report, report)

    state = "cancelled" if result.cancelled else "converged" if result.converged else "not converged"
    reason = result.stop_reason
    say(
        f"{state}{f' ({reason})' if reason and reason != state else ''} after "
        f"{len(result.iterations)} iterations, landmark error "
        f"{_fmt(result.landmark_error_diag100, '.4g')} (bounding-box diagonal 100), "
        f"{_fmt(result.total_seconds, '.2f')} s; wrote {out_path}{f' and {args.report}' if args.report else ''}"
    )
    return EXIT_INTERRUPTED if result.cancelled else EXIT_OK


@contextlib.contextmanager
def _interrupt_cancels(event, say):
    """First SIGINT sets ``event`` (the solver stops at its best iterate); the second raises
    KeyboardInterrupt. Only in the main thread (signal handlers cannot be set elsewhere)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        if event.is_set():
            raise KeyboardInterrupt
        event.set()
        say("interrupt: stopping at the best iterate so far (Ctrl-C again to abort)")

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def main(argv=None, err=None):
    """Entry point of ``python -m plastic_deform.solver``; returns the exit status."""
    err = sys.stderr if err is None else err
    args = build_parser().parse_args(argv)
    try:
        if args.command == "solve":
            return run_solve(args, err)
        raise InputError(f"unknown command {args.command!r}")  # pragma: no cover (argparse)
    except (InputError, SolverError) as exc:
        print(f"error: {_one_line(exc)}", file=err, flush=True)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("error: interrupted; nothing written", file=err, flush=True)
        return EXIT_INTERRUPTED
