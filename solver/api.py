"""The solver's public entry point: :func:`solve` and the types it takes and returns."""

import dataclasses
import functools
import numbers
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from . import warm_start as warm
from .backend import get_backend
from .continuation import resumed
from .equilibrium import rigid_gauge
from .errors import SolverError
from .gauss_newton import GaussNewton, Timings
from .locality import check_protect, locality
from .loose import bind, follow
from .mesh import check_geometry, check_landmarks
from .plasticity import identity_plasticity
from .reuse import Reuse, fingerprint
from .shell import Dofs, Shell, Tie
from .symmetry import AXES, mirror_gauge, mirror_map, mirrored_landmarks


#: What each mode sets where the settings leave it None: the starting bias β, the floor of α and
#: the weight of |p|² in the damping metric. ``edit`` damps steps in the L2 norm, so each puts
#: the plastic change near where the landmarks pull; ``grow`` damps in the smoothness norm, so
#: uniform growth is a cheap step. α spreads plastic change (uniform growth costs it nothing):
#: an edit lowers it further, its bias keeping the problem well posed; with no bias (``grow``)
#: α is all that regularizes, and below 1e-8 the steps distort (the paper's Fig. 6g).
MODE_DEFAULTS = {"edit": {"beta": 0.1, "alpha_min": 1e-10, "damping_l2": 1e4},
                 "grow": {"beta": 0.0, "alpha_min": 1e-8, "damping_l2": 1e-2}}


@dataclass(frozen=True)
class Settings:
    """Solver settings. Lengths are relative to the mesh's bounding-box diagonal (scale-free).

    alpha: smoothness of the plastic field (|Lp|², area-weighted) the solve starts with. Higher:
        broader, smoother deformation (one landmark can grow a whole part uniformly). While
        landmarks are farther than ``landmark_tolerance``, α is lowered tenfold whenever progress
        stalls (Φ decreases by less than ``continuation`` in an iteration), down to
        ``alpha_min`` (None: the mode's, edit 1e-10, grow 1e-8): the floor trades landmark
        accuracy for smoothness; a lower α also keeps an edit nearer the pull. With no stage
        left, the solve stops when landmarks are reached or Φ decreases by less than
        ``tolerance``.
    mode: ``"edit"`` (default): the least plastic change that reaches the landmarks; the bias
        toward the input is weighted by distance from the pulled landmarks (``locality.py``).
        Only while the landmarks are not reached does its cheap region widen, then the bias
        relax tenfold down to ``beta_min`` (a β stage also ends once the landmarks stop
        approaching): the rest of the shape keeps its size and form.
        ``"grow"``: free growth (β = 0 unless set), e.g. a whole part scaled up from one
        landmark. The mode also sets ``damping_l2`` unless given (``MODE_DEFAULTS``).
    beta: bias toward the input shape (|p − p0|²); None takes the mode's (edit 0.1, grow 0).
        0 lets the shape grow or shrink freely (uniform scaling costs nothing); higher keeps
        more of the original proportions. In ``edit`` mode this is the starting bias.
    falloff: plastic change only within this distance of the pulled landmarks (fraction of the
        bounding-box diagonal, straight-line), blending smoothly into the untouched rest over
        its outer two thirds; 0 = everywhere.
    follow_loose_parts: a part with no landmark and no anchor (eyes, buttons) moves with the
        surface nearest to it (rigidly in ``edit``, with its scale in ``grow``); off: it stays.
    thickness: shell thickness h of the result. Thinner follows the plastic stretch more
        exactly (uniform growth gives the exactly scaled shape as h → 0); thicker resists bending
        more and smooths. It is never below ``thickness_floor`` mean edge lengths: a shell much
        thinner than its triangles is floppy and the solve stalls.
    thickness_start: the solve starts with this thicker shell, which does not buckle on the way
        through large rotations, and halves it down to ``thickness`` as progress stalls (a
        halving without an equilibrium is not taken; ``messages`` says so).
    landmark_tolerance: landmark distance (bounding-box diagonal = 100) that counts as reached.
    symmetry: ``"x"``, ``"y"`` or ``"z"``: a mirror-symmetric solve about the bounding-box centre
        plane normal to that axis (``symmetry.py``); each landmark and anchor gets its mirror
        partner where it has none. The mesh must be symmetric. ``""``: off.
    """
    alpha: float = 1e-6
    alpha_min: float = None
    mode: str = "edit"
    beta: float = None
    beta_min: float = 1e-5
    falloff: float = 0.0
    follow_loose_parts: bool = True
    symmetry: str = ""
    thickness: float = 0.01
    thickness_start: float = 0.01
    thickness_floor: float = 0.15
    poisson: float = 0.3
    landmark_weight: float = 1.0
    max_iters: int = 40
    continuation: float = 1e-2         # progress per iteration (fraction of Φ) that ends a continuation stage
    tolerance: float = 1e-3            # ... that ends the solve once no stage is left
    landmark_tolerance: float = 0.1
    max_newton: int = 60               # Newton iterations for the first equilibrium
    trial_newton: int = 12             # ... for each trial step (warm-started from the predictor)
    cg_max_iters: int = 200
    cg_tolerance: float = 1e-3         # relative residual of the LM step's CG when J is not formed
    damping: float = 1e-4              # initial Levenberg–Marquardt μ (in the smoothness metric)
    damping_l2: float = None           # weight of |p|² in that metric (None: the mode's)
    max_displacement: float = 0.25     # largest predicted vertex move per iteration (trust region)
    prealign: bool = True              # shape matching of free rigid motions before iterating
    backend: str = "auto"

    def __post_init__(self):
        """The one check of settings on the solver side (the command line and the add-on rely
        on it): each field has its default's type (None allowed where the default is None),
        the mode is known and weights are numbers >= 0."""
        for f in dataclasses.fields(self):
            value, kind = getattr(self, f.name), _FIELD_TYPES[f.name]
            if value is None and f.default is None:
                continue
            if isinstance(value, bool) != (kind is bool) or not isinstance(value, _ACCEPTS[kind]):
                raise SolverError(f"setting {f.name!r} must be a {kind.__name__}, got {value!r}")
        if self.mode not in MODE_DEFAULTS:
            raise SolverError(f"unknown mode {self.mode!r}: 'edit' or 'grow'")
        if self.symmetry not in ("", *AXES):
            raise SolverError(f"unknown symmetry {self.symmetry!r}: 'x', 'y', 'z' or '' (off)")
        for name in ("beta", "beta_min", "falloff", "alpha", "alpha_min", "damping_l2"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value >= 0):
                raise SolverError(f"setting {name!r} must be a number >= 0, got {value!r}")

    def resolved(self, name):
        """The value of setting ``name`` in use: the explicit one, else the mode's."""
        value = getattr(self, name)
        return MODE_DEFAULTS[self.mode][name] if value is None else float(value)

    @classmethod
    def field_names(cls):
        return [f.name for f in dataclasses.fields(cls)]

    def replace(self, **changes):
        unknown = set(changes) - set(self.field_names())
        if unknown:
            raise SolverError(f"unknown settings: {', '.join(sorted(unknown))}; "
                              f"valid: {', '.join(self.field_names())}")
        return dataclasses.replace(self, **changes)


#: The type each setting has (that of its default; float where the default is None), and the
#: values accepted for it (numpy scalars too).
_FIELD_TYPES = {f.name: type(f.default) if f.default is not None else float
                for f in dataclasses.fields(Settings)}
_ACCEPTS = {bool: bool, int: numbers.Integral, float: numbers.Real, str: str}


@dataclass
class PlasticState:
    """Per-triangle plastic DoFs: stretch ``s`` (m, 3) = (U00, U01, U11) and rotation ``theta`` (m, 3).

    A warm start from this state resumes where its solve ended: ``vertices`` (n, 3), the shape it
    produced (thin shells have several equilibria: this picks the same one), and the ``alpha``,
    ``thickness``, ``beta`` and ``spread`` (of an edit's cheap region, ``locality.py``) its
    continuation reached (see :class:`Settings`). All are optional.
    """
    s: np.ndarray
    theta: np.ndarray
    alpha: float = None
    thickness: float = None
    vertices: np.ndarray = None
    beta: float = None
    spread: float = None

    def as_array(self):
        return np.concatenate([self.s, self.theta], axis=1)

    @classmethod
    def from_array(cls, a, alpha=None, thickness=None, vertices=None, beta=None, spread=None):
        a = np.asarray(a, dtype=np.float64).reshape(-1, 6)
        return cls(a[:, :3].copy(), a[:, 3:].copy(), alpha, thickness, vertices, beta, spread)

    @classmethod
    def identity(cls, m):
        return cls.from_array(identity_plasticity(m))


@dataclass
class SolveResult:
    vertices: np.ndarray
    plastic: PlasticState
    iterations: list
    converged: bool
    cancelled: bool
    stop_reason: str
    messages: list
    landmark_error_diag100: float
    total_seconds: float
    backend: str
    settings: Settings
    timings: dict = field(default_factory=dict)

    def as_report(self):
        return {
            "iterations": [it.as_dict() for it in self.iterations],
            "landmark_error_diag100": self.landmark_error_diag100,
            "total_seconds": self.total_seconds,
            "backend": self.backend,
            "converged": self.converged,
            "cancelled": self.cancelled,
            "stop_reason": self.stop_reason,
            "messages": list(self.messages),
            "timings": dict(self.timings),
            "settings": dataclasses.asdict(self.settings),
        }


class NormalizedProblem:
    """One solve's fixed data on the normalized mesh: DoFs with anchors and gauges, the shell,
    landmark selection and weights, and the rigid DoFs of components the anchors do not pin.
    Landmark ``ℓ`` sits at ``(W @ x)[ℓ]``: ``W`` (k, n) csr holds identity rows for vertex
    landmarks and barycentric rows for surface points (:func:`~.mesh.check_landmarks`); the
    surface anchors ``A`` (s, n) csr are held at ``A @ X`` by a :class:`~.shell.Tie`.
    (The add-on's ``operators.data.Problem`` is another thing: a Blender object's gathered input.)"""

    def __init__(self, X, topology, W, targets, weights, fixed, A, settings, scale, messages,
                 reuse, protect, mirror=None):
        n = len(X)
        self.mirror = mirror
        self.X, self.W, self.targets, self.messages = X, W, targets, messages
        self.face_component = topology.face_component
        self.scale, self.to_diag100 = scale, 100.0 / scale
        fixed_mask = np.zeros((n, 3), bool)
        fixed_mask[fixed] = True
        fixed_mask[~topology.referenced] = True
        frames, self.rigid = {}, []
        self.landmark_group = np.full(W.shape[0], -1)
        is_anchor = np.zeros(n, bool)
        is_anchor[fixed] = True
        lm_comp = topology.vertex_component[W.indices[W.indptr[:-1]]]  # a face is in one part
        held_points, held_comp = A @ X, topology.vertex_component[A.indices[A.indptr[:-1]]]
        tied = np.zeros(n, bool)
        tied[A.indices] = True
        loose, parts = [], []
        for c in range(topology.n_components):
            verts = np.flatnonzero(topology.vertex_component == c)
            anchors = np.vstack([X[verts[is_anchor[verts]]], held_points[held_comp == c]])
            mine = lm_comp == c
            if not mine.any():
                if not len(anchors):
                    loose.append(c)
                fixed_mask[verts] = True
                continue
            parts.append((c, verts, anchors, mine))
        # With a mirror, solve for the symmetric displacements only (half the unknowns, half the
        # elements) where every part's gauge allows it; otherwise the whole mesh, projected.
        gauges, why = None, None
        if mirror is not None:
            gauges = [mirror_gauge(mirror, X, verts, anchors) for _, verts, anchors, _ in parts]
            why = ("surface anchors" if A.shape[0] else
                   "held vertices that are not mirror images"
                   if not np.array_equal(fixed_mask, fixed_mask[mirror.vertices]) else
                   "a part without anchors that hold it" if any(g is None for g in gauges) else None)
            messages.append(f"solved on the whole mesh ({why})" if why else "solved on one mirror half")
            gauges = None if why else gauges
        self.halved = gauges is not None
        if gauges is None:
            gauges = [rigid_gauge(X, verts, anchors, tied) for _, verts, anchors, _ in parts]
        for (c, verts, anchors, mine), (pins, rigid) in zip(parts, gauges):
            for v, (F, axes) in pins.items():
                frames[int(v)] = F
                fixed_mask[v] |= axes
            if rigid is not None:
                self.landmark_group[mine] = len(self.rigid)
                self.rigid.append(rigid)
                free = ("no anchor" if not len(anchors) else
                        "one anchor" if np.ptp(anchors, axis=0).max() <= 1e-9 else "collinear anchors")
                messages.append(f"part {c} has {free}: its placement is solved as a rigid motion")
        self.n_rigid = sum(g.size for g in self.rigid)
        solved = set(range(topology.n_components)) - set(loose)
        self.bindings = (bind(X, topology.vertex_component, loose, solved)
                         if settings.follow_loose_parts else [])
        hosts = {b.part: b.host for b in self.bindings}
        for c in loose:
            size = int((topology.vertex_component == c).sum())
            messages.append(f"part {c} ({size} vertices) has no landmark or anchor: "
                            + (f"follows part {hosts[c]}" if c in hosts else "left in place"))
        self.locality = locality(X, topology.faces, W @ X, targets, settings.mode,
                                 settings.falloff, protect, is_anchor)
        # Vertices that cannot move: their input coordinates are returned bit for bit.
        self.stationary = fixed_mask.all(axis=1)
        for g in self.rigid:
            self.stationary[g.vertices] = False
        self.stationary[fixed] = True        # rigid motions left free by anchors keep them in place
        edges = topology.edges
        mean_edge = float(np.linalg.norm(X[edges[:, 0]] - X[edges[:, 1]], axis=1).mean())
        floor = settings.thickness_floor * mean_edge
        self.thickness = max(settings.thickness, floor)
        self.thickness_start = max(settings.thickness_start, self.thickness)
        if self.thickness > settings.thickness:
            messages.append(f"shell thickness raised to {self.thickness:.4g} of the size "
                            f"({settings.thickness_floor} mean edge lengths) for this coarse mesh")
        gauged = sorted(frames)
        self.shell_key = fingerprint(X, topology.faces, topology.opposite, fixed_mask,
                                     np.array(gauged, int), np.array([frames[v] for v in gauged]),
                                     settings.poisson, A.indptr, A.indices, A.data, self.halved)

        def build():
            if self.halved:
                dofs = Dofs(n, fixed_mask, frames, mirror=(mirror.vertices, mirror.reflection()))
                return dofs, Shell(X, topology, dofs, self.thickness_start, settings.poisson,
                                   *mirror.elements(), mirror.plastic_projection())
            untied = fixed_mask.any(axis=1)
            untied[gauged] = True                # pivots are whole, unrotated vertices
            dofs = Dofs(n, fixed_mask, frames, Tie(A, X, ~untied) if A.shape[0] else None)
            return dofs, Shell(X, topology, dofs, self.thickness_start, settings.poisson)

        # The shell's own thickness is that of its first solve: the loop takes each stage's
        # thickness from it (Shell.with_thickness) and never changes it.
        self.dofs, self.shell = reuse.get("shell", self.shell_key, build)
        support = np.unique(W.indices)
        self.C = (sp.kron(W[:, support], sp.eye(3)) @ self.dofs.x_to_free_rows(support)).tocsr()
        self.weights = weights / weights.sum()
        self.sqrt_w = np.sqrt(settings.landmark_weight * self.weights)


def _as_cancel(cancel):
    if cancel is None:
        return lambda: False
    if isinstance(cancel, threading.Event) or hasattr(cancel, "is_set"):
        return cancel.is_set
    return cancel


@dataclass
class Setup:
    """A validated, normalized problem ready to iterate: ``X = (vertices − center) / scale``."""
    vertices: np.ndarray
    W: object                 # (k, n) csr: landmark ℓ at (W @ vertices)[ℓ]
    targets: np.ndarray
    topology: object
    center: np.ndarray
    scale: float
    problem: NormalizedProblem
    gn: GaussNewton
    backend: object
    messages: list


def prepare(vertices, triangles, landmarks, targets, fixed=(), settings=None, weights=None,
            reuse=None, protect=None):
    """Validate input and build the normalized problem (raises SolverError on bad input).
    ``reuse``: a :class:`~.reuse.Reuse` holding pieces of earlier solves on the same mesh;
    ``protect``: per-vertex weights in [0, 1] (see :func:`solve`)."""
    settings = settings or Settings()
    reuse = reuse if reuse is not None else Reuse()
    backend = get_backend(settings.backend)
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    check_geometry(vertices, triangles)
    topology = reuse.get("topology", fingerprint(triangles, len(vertices), backend.name),
                         lambda: backend.topology(triangles, len(vertices)))
    W, targets, fixed, weights, anchors = check_landmarks(
        len(vertices), landmarks, targets, fixed, weights, referenced=topology.referenced,
        triangles=triangles)
    protect = check_protect(len(vertices), protect)
    messages = []
    if len(topology.nonmanifold_vertices):
        messages.append(f"{len(topology.nonmanifold_vertices)} non-manifold vertices (bowties)")
    used = vertices[topology.referenced]
    lo, hi = used.min(0), used.max(0)
    center, scale = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    X = (vertices - center) / scale
    X[~topology.referenced] = 0.0
    targets, mirror = (targets - center) / scale, None
    if settings.symmetry:
        mirror = mirror_map(X, triangles, settings.symmetry)
        k = W.shape[0]
        W, targets, weights = mirrored_landmarks(mirror, W, targets, weights, 1.0)
        fixed = np.union1d(fixed, mirror.vertices[fixed]).astype(np.int64)
        if anchors.shape[0]:
            anchors = mirrored_landmarks(mirror, anchors, anchors @ X, np.ones(anchors.shape[0]), 1.0)[0]
        protect = np.maximum(protect, protect[mirror.vertices])
        messages.append(f"symmetric about {settings.symmetry}: {W.shape[0] - k} landmarks mirrored")
    problem = NormalizedProblem(X, topology, W, targets, weights, fixed, anchors,
                                settings, scale, messages, reuse, protect, mirror)
    targets = targets * scale + center
    gn = GaussNewton(problem, settings, backend, Timings(), reuse)
    return Setup(vertices, W, targets, topology, center, scale, problem, gn, backend, messages)


def solve(vertices, triangles, landmarks, targets, fixed=(), settings=None, *,
          progress=None, cancel=None, warm_start=None, weights=None, reuse=None, protect=None):
    """Deform a triangle mesh so landmark vertices reach their targets (Wen, Wang, Barbič).

    vertices (n, 3), triangles (m, 3) consistently oriented; landmarks: k vertex indices, or a
    list whose entries are vertex indices or surface points ``(face, (w0, w1, w2))`` (the point
    ``Σ w_i vertices[triangles[face, i]]``, w ≥ 0 summing to 1), with targets (k, 3); fixed:
    anchors held at their rest positions, vertex indices or surface points of the same form
    (held exactly, docs/design.md §6); weights (k,) per-landmark.
    progress(iteration, vertices) is called once per Gauss-Newton iteration (index 0 = start);
    cancel is a threading.Event or a callable returning True to stop (the best iterate so far is
    returned with ``cancelled=True``); warm_start is a :class:`PlasticState` on the same triangles;
    reuse is a :class:`~.reuse.Reuse` shared by successive solves on one mesh (the result is the
    same, the set-up and regularizer factors are not rebuilt); protect is ``[[vertex, weight],
    ...]`` or an (n,) array of weights in [0, 1] that keep a region's plastic state at the input
    (1: held exactly; faces take the mean of their vertices).
    Raises :class:`SolverError` (MeshError, LandmarkError) on bad input.
    """
    start = time.perf_counter()
    settings = settings or Settings()
    reuse = reuse if reuse is not None else Reuse()
    reuse.drop_pending()
    hits_before = Counter(reuse.hits)
    setup = prepare(vertices, triangles, landmarks, targets, fixed, settings, weights, reuse,
                    protect)
    gn, topology = setup.gn, setup.topology
    vertices, W, targets = setup.vertices, setup.W, setup.targets
    center, scale, m = setup.center, setup.scale, len(topology.faces)
    if warm_start is not None and warm_start.as_array().shape != (m, 6):
        raise SolverError(f"warm start has {len(warm_start.s)} triangles, the mesh has {m}")
    timings = gn.timings
    X = X0 = setup.problem.X
    bound = np.zeros(len(vertices), bool)
    for b in setup.problem.bindings:
        bound[b.vertices] = True
    if warm_start is not None:
        gn.enter(resumed(gn.stage, settings, warm_start.alpha, warm_start.thickness,
                         warm_start.beta, warm_start.spread))
        if warm_start.vertices is not None:
            if np.shape(warm_start.vertices) != vertices.shape:
                raise SolverError(f"warm start has {len(warm_start.vertices)} vertices, the mesh has {len(vertices)}")
            X = np.where(setup.problem.stationary[:, None], X, (warm_start.vertices - center) / scale)
            X = setup.problem.dofs.constrain(X)
    timings.add("setup", start)
    p0 = (warm_start.as_array() if warm_start is not None else identity_plasticity(m)).ravel()
    p0 = np.where(gn.free, p0, gn.p0)            # frozen faces start (and stay) at the input
    p0 = gn.symmetric(p0)
    clock = lambda: time.perf_counter() - start  # noqa: E731

    still, bindings = setup.problem.stationary, setup.problem.bindings
    scaled = settings.mode == "grow"

    mirror = setup.problem.mirror

    def output(x):
        if mirror is not None:   # the rigid motion a single anchor leaves free is not projected
            x = mirror.symmetric_positions(x)
        out = follow(X0, x, bindings, scaled) * scale + center
        out[still & ~bound] = vertices[still & ~bound]
        return out

    def report(iteration, x):
        if progress is not None:
            progress(iteration, output(x))

    # A warm start from the last result on this shell begins at its kept final state.
    shell_key, backend = setup.problem.shell_key, setup.backend.name
    start_vertices = None if warm_start is None else warm_start.vertices
    kept_state = warm.find(reuse, warm.kept_key(shell_key, backend, gn.stage.thickness, p0, start_vertices))
    run = gn.run(p0, X, report, _as_cancel(cancel), clock, kept_state)
    if run.state is None:
        out, p = vertices.copy(), p0
    else:
        out = output(gn.positions(run.state.x, run.state.motions))
        p = run.state.p
        warm.keep(reuse, warm.kept_key(shell_key, backend, run.stage.thickness, p, out), run.state)
        reuse.after(functools.partial(gn.prepare_next, run.state))
    err = np.linalg.norm(W @ out - targets, axis=1).max() * 100.0 / scale
    stage = run.stage
    plastic = PlasticState.from_array(p, stage.alpha, stage.thickness, out.copy(), stage.beta,
                                      stage.spread)
    for name, n in (reuse.hits - hits_before).items():
        timings.count("reused_" + name, n)
    return SolveResult(out, plastic, run.iterations, run.converged, run.cancelled, run.stop.value,
                       setup.messages + run.messages, float(err), time.perf_counter() - start,
                       backend, settings, dict(timings))
