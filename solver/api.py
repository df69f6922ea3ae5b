"""The solver's public entry point: :func:`solve` and the types it takes and returns."""

import dataclasses
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .backend import get_backend
from .equilibrium import rigid_gauge
from .errors import SolverError
from .gauss_newton import GaussNewton, Iteration, Timings
from .mesh import check_geometry, check_landmarks
from .plasticity import identity_plasticity
from .shell import Dofs, Shell


@dataclass(frozen=True)
class Settings:
    """Solver settings. Lengths are relative to the mesh's bounding-box diagonal (scale-free).

    alpha: smoothness of the plastic field (|Lp|², area-weighted). Higher: broader, smoother
        deformation, landmarks reached less exactly. Lower: more local, can crease.
    beta: bias toward the input shape (|p − p0|²). 0 lets the shape grow or shrink freely
        (uniform scaling costs nothing); higher keeps more of the original proportions.
    thickness: shell thickness h. Thinner follows the plastic stretch more exactly; thicker
        resists bending more and smooths.
    """
    alpha: float = 1e-3
    beta: float = 1e-4
    thickness: float = 0.01
    poisson: float = 0.3
    landmark_weight: float = 1.0
    max_iters: int = 30
    tolerance: float = 1e-4            # stop when Φ decreases by less than this fraction
    landmark_tolerance: float = 0.01   # stop when every landmark is this close (diagonal = 100)
    max_newton: int = 60               # Newton iterations for the first equilibrium
    trial_newton: int = 12             # ... for each trial step (warm-started from the predictor)
    cg_max_iters: int = 200
    cg_tolerance: float = 1e-6
    damping: float = 1e-4              # initial Levenberg–Marquardt μ
    prealign: bool = True              # shape matching of free rigid motions before iterating
    backend: str = "auto"

    @classmethod
    def field_names(cls):
        return [f.name for f in dataclasses.fields(cls)]

    def replace(self, **changes):
        unknown = set(changes) - set(self.field_names())
        if unknown:
            raise SolverError(f"unknown settings: {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)


@dataclass
class PlasticState:
    """Per-triangle plastic DoFs: stretch ``s`` (m, 3) = (U00, U01, U11) and rotation ``theta`` (m, 3)."""
    s: np.ndarray
    theta: np.ndarray

    def as_array(self):
        return np.concatenate([self.s, self.theta], axis=1)

    @classmethod
    def from_array(cls, a):
        a = np.asarray(a, dtype=np.float64).reshape(-1, 6)
        return cls(a[:, :3].copy(), a[:, 3:].copy())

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


class Problem:
    """One solve's fixed data on the normalized mesh: DoFs with anchors and gauges, the shell,
    landmark selection and weights, and the rigid DoFs of components the anchors do not pin."""

    def __init__(self, X, topology, landmarks, targets, weights, fixed, settings, scale, messages):
        n = len(X)
        self.X, self.landmarks, self.targets = X, landmarks, targets
        self.scale, self.to_diag100 = scale, 100.0 / scale
        fixed_mask = np.zeros((n, 3), bool)
        fixed_mask[fixed] = True
        fixed_mask[~topology.referenced] = True
        frames, self.rigid = {}, []
        self.landmark_group = np.full(len(landmarks), -1)
        is_anchor = np.zeros(n, bool)
        is_anchor[fixed] = True
        lm_comp = topology.vertex_component[landmarks]
        for c in range(topology.n_components):
            verts = np.flatnonzero(topology.vertex_component == c)
            anchors = verts[is_anchor[verts]]
            mine = lm_comp == c
            if not mine.any():
                if not len(anchors):
                    messages.append(f"part {c} ({len(verts)} vertices) has no landmark or anchor: left in place")
                fixed_mask[verts] = True
                continue
            pins, rigid = rigid_gauge(X, verts, anchors)
            for v, (F, axes) in pins.items():
                frames[int(v)] = F
                fixed_mask[v] |= axes
            if rigid is not None:
                self.landmark_group[mine] = len(self.rigid)
                self.rigid.append(rigid)
                free = ("collinear anchors" if rigid.rotation_basis.shape[1] == 1 else
                        "one anchor" if len(anchors) else "no anchor")
                messages.append(f"part {c} has {free}: its placement is solved as a rigid motion")
        self.n_rigid = sum(g.size for g in self.rigid)
        self.dofs = Dofs(n, fixed_mask, frames)
        self.shell = Shell(X, topology, self.dofs, settings.thickness, settings.poisson)
        self.C = self.dofs.x_to_free_rows(landmarks)
        self.weights = weights / weights.sum()
        self.sqrt_w = np.sqrt(settings.landmark_weight * self.weights)


def _as_cancel(cancel):
    if cancel is None:
        return lambda: False
    if isinstance(cancel, threading.Event) or hasattr(cancel, "is_set"):
        return cancel.is_set
    return cancel


def solve(vertices, triangles, landmarks, targets, fixed=(), settings=None, *,
          progress=None, cancel=None, warm_start=None, weights=None):
    """Deform a triangle mesh so landmark vertices reach their targets (Wen, Wang, Barbič).

    vertices (n, 3), triangles (m, 3) consistently oriented; landmarks (k,) vertex indices with
    targets (k, 3); fixed: anchor vertices held at their rest positions; weights (k,) per-landmark.
    progress(iteration, vertices) is called once per Gauss-Newton iteration (index 0 = start);
    cancel is a threading.Event or a callable returning True to stop (the best iterate so far is
    returned with ``cancelled=True``); warm_start is a :class:`PlasticState` on the same triangles.
    Raises :class:`SolverError` (MeshError, LandmarkError) on bad input.
    """
    start = time.perf_counter()
    settings = settings or Settings()
    backend = get_backend(settings.backend)
    vertices = np.asarray(vertices, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    check_geometry(vertices, triangles)
    topology = backend.topology(triangles, len(vertices))
    landmarks, targets, fixed, weights = check_landmarks(
        len(vertices), landmarks, targets, fixed, weights, referenced=topology.referenced)
    m = len(triangles)
    if warm_start is not None and warm_start.as_array().shape != (m, 6):
        raise SolverError(f"warm start has {len(warm_start.s)} triangles, the mesh has {m}")
    messages = []
    if len(topology.nonmanifold_vertices):
        messages.append(f"{len(topology.nonmanifold_vertices)} non-manifold vertices (bowties)")

    used = vertices[topology.referenced]
    lo, hi = used.min(0), used.max(0)
    center, scale = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    X = (vertices - center) / scale
    X[~topology.referenced] = 0.0
    d = (targets - center) / scale

    problem = Problem(X, topology, landmarks, d, weights, fixed, settings, scale, messages)
    timings = Timings()
    timings.add("setup", start)
    gn = GaussNewton(problem, settings, backend, timings)
    p0 = (warm_start.as_array() if warm_start is not None else identity_plasticity(m)).ravel()
    clock = lambda: time.perf_counter() - start  # noqa: E731

    def report(iteration, x):
        if progress is not None:
            out = x * scale + center
            out[~topology.referenced] = vertices[~topology.referenced]
            progress(iteration, out)

    state, history, reason, converged, cancelled = gn.run(p0, X, report, _as_cancel(cancel), clock)
    if state is None:
        out, p = vertices.copy(), p0
    else:
        out = gn.positions(state.x, state.motions) * scale + center
        out[~topology.referenced] = vertices[~topology.referenced]
        p = state.p
    err = np.linalg.norm(out[landmarks] - targets, axis=1).max() * 100.0 / scale
    return SolveResult(out, PlasticState.from_array(p), history, converged, cancelled, reason, messages,
                       float(err), time.perf_counter() - start, backend.name, settings, dict(timings))
