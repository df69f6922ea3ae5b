"""Static equilibrium x̃(p) = argmin_x E_e(x; p) with anchors held fixed (paper Eq. 16; docs/design.md §6).

Newton with an Armijo backtracking line search on the reduced DoFs. Anchors are eliminated, not
penalized. Where the anchors of a connected component leave rigid motions free (none, one, or
collinear anchors), :func:`rigid_gauge` pins exactly the remaining modes with a few coordinates of
gauge vertices in rotated frames; the outer problem gets the matching rigid DoFs (:class:`Rigid`).
"""

import copy
import logging
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .factorization import SingularMatrix
from .forms import face_normals
from .linalg import cross, normalize, rodrigues, skew

log = logging.getLogger(__name__)

#: Relative Newton decrement −g·dx / |E| at which x is x̃: the energy is within about this much
#: of its minimum (soft modes of thin shells move x but not E).
CONVERGED = 2e-10
#: A full exact Newton step with decrement −g·dx below SETTLED·|E| whose energy decrease matches
#: the quadratic model (within 5%) ends the solve: the next decrement would be far below
#: :data:`CONVERGED`, so the confirming assembly and factorization are skipped ...
SETTLED = 2e-8
#: ... and moves no coordinate more than this (diagonal 1): K and B from before the step are
#: then those at x̃ to that much. Larger steps changed the path of a buckling case (1% of its size).
SETTLED_STEP = 1e-6


@dataclass(frozen=True)
class Rigid:
    """Rigid DoFs of one component: ``x ↦ Q (x − origin) + origin + t``.

    ``rotation_basis`` (3, r) spans the free rotation axes, ``translation_basis`` (3, s) the free
    translations. The motion itself, a pair ``(Q, t)``, is part of the solver state.
    """
    vertices: np.ndarray
    origin: np.ndarray
    rotation_basis: np.ndarray
    translation_basis: np.ndarray

    @property
    def size(self):
        return self.rotation_basis.shape[1] + self.translation_basis.shape[1]

    def apply(self, x, motion):
        Q, t = motion
        return (x - self.origin) @ Q.T + self.origin + t

    def jacobian(self, x, motion):
        """d apply(x) / d(δω, δt) for a motion composed on the left: (k, 3, size)."""
        moved = (x - self.origin) @ motion[0].T
        Jr = -skew(moved) @ self.rotation_basis
        Jt = np.broadcast_to(self.translation_basis, (len(moved),) + self.translation_basis.shape)
        return np.concatenate([Jr, Jt], axis=2)

    def update(self, motion, delta):
        r = self.rotation_basis.shape[1]
        Q, t = motion
        return rodrigues(self.rotation_basis @ delta[:r]) @ Q, t + self.translation_basis @ delta[r:]

    def fit(self, points, targets, weights):
        """Best motion of ``points`` onto ``targets`` within the free modes (shape matching).

        Rotations the points do not determine (fewer than two independent directions) stay at
        the identity or the minimal rotation, never an arbitrary one.
        """
        w = weights / weights.sum()
        translate = self.translation_basis.shape[1] == 3
        cp, ct = (w @ points, w @ targets) if translate else (self.origin, self.origin)
        P, T = points - cp, targets - ct
        r = self.rotation_basis.shape[1]
        Q = np.eye(3)
        if r == 3:
            H = (P * w[:, None]).T @ T
            U, sv, Vt = np.linalg.svd(H)
            if sv[1] > 1e-9 * max(sv[0], 1e-300):
                D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
                Q = Vt.T @ D @ U.T
            elif sv[0] > 0:
                Q = _minimal_rotation(U[:, 0], Vt[0])
        elif r == 1:
            a = self.rotation_basis[:, 0]
            Pp, Tp = P - np.outer(P @ a, a), T - np.outer(T @ a, a)
            angle = np.arctan2((w * (cross(Pp, Tp) @ a)).sum(), (w * (Pp * Tp).sum(1)).sum())
            Q = rodrigues(a * angle)
        t = ct - (Q @ (cp - self.origin) + self.origin) if translate else np.zeros(3)
        return Q, t


def _minimal_rotation(u, v):
    """Rotation taking unit vector u to unit vector v about u x v."""
    axis = np.cross(u, v)
    s, c = np.linalg.norm(axis), float(np.clip(u @ v, -1, 1))
    if s < 1e-12:
        return np.eye(3)
    return rodrigues(axis / s * np.arctan2(s, c))


def _frame(u, v):
    """Orthonormal frame with first axis u and second axis in span(u, v)."""
    a = normalize(u)
    b = normalize(v - (v @ a) * a)
    return np.stack([a, b, np.cross(a, b)], axis=1)


def rigid_gauge(X, vertices, anchors, avoid=None, tol=1e-6):
    """Gauge pins and rigid DoFs for one component.

    ``anchors`` (a, 3): the points held in place (anchor vertices and surface anchors);
    ``avoid`` (n,) bool: vertices not to pin where others will do (those of surface anchors,
    whose coordinates the anchor ties together, :class:`~.shell.Tie`).
    Returns ``(pins, rigid)``: ``pins`` maps a vertex to ``(frame (3, 3), fixed_axes (3,) bool)``;
    ``rigid`` is a :class:`Rigid` or None when the anchors already pin every rigid mode.
    """
    P = X[vertices]
    scale = np.ptp(P, axis=0).max() or 1.0
    A = np.asarray(anchors, dtype=np.float64).reshape(-1, 3)
    pickable = np.ones(len(vertices), bool) if avoid is None else ~avoid[vertices]
    if not pickable.any():
        pickable[:] = True
    rank = 0
    if len(A):
        sv = np.linalg.svd(A - A.mean(0), compute_uv=False)
        rank = 1 + int((sv > tol * scale).sum())                # points, line, plane
    if rank >= 3:
        return {}, None

    def farthest(from_pts_dist):
        return vertices[int(np.argmax(np.where(pickable, from_pts_dist, -np.inf)))]

    pins = {}
    if rank == 2:                                                # collinear anchors: spin about the line
        o = A[0]
        axis = normalize((A - A.mean(0))[np.argmax(np.linalg.norm(A - A.mean(0), axis=1))])
        off = (P - o) - np.outer((P - o) @ axis, axis)
        c = farthest(np.linalg.norm(off, axis=1))
        pins[c] = (_frame(axis, X[c] - o), np.array([False, False, True]))
        return pins, Rigid(vertices, o, axis[:, None], np.zeros((3, 0)))
    if rank == 1:
        o = A[0]
        translations = np.zeros((3, 0))
    else:
        a = farthest(-np.linalg.norm(P - P.mean(0), axis=1))     # the most central vertex
        pins[a] = (np.eye(3), np.array([True, True, True]))
        o = X[a]
        translations = np.eye(3)
    b = farthest(np.linalg.norm(P - o, axis=1))
    u = normalize(X[b] - o)
    off = (P - o) - np.outer((P - o) @ u, u)
    c = farthest(np.linalg.norm(off, axis=1))
    frame = _frame(u, X[c] - o)
    pins[b] = (frame, np.array([False, True, True]))
    pins[c] = (frame, np.array([False, False, True]))
    return pins, Rigid(vertices, o.copy(), np.eye(3), translations)


@dataclass
class EquilibriumResult:
    x: np.ndarray
    converged: bool
    iterations: int
    factor: object = None          # factor of the exact K at x (when available)
    derivs: dict = None            # derivatives at x; "B" may be a function that computes it


class Equilibrium:
    """Newton solver for x̃(p) on a :class:`~.shell.Shell`."""

    def __init__(self, shell, backend, timings, xtol=1e-9, max_iters=40):
        self.shell, self.backend, self.timings = shell, backend, timings
        self.xtol, self.max_iters = xtol, max_iters

    def on(self, shell):
        """This solver (same tolerances) for another shell, e.g. a thinner one."""
        out = copy.copy(self)
        out.shell = shell
        return out

    def _derivatives(self, x, plastic, **kw):
        t0 = time.perf_counter()
        d = self.shell.derivatives(x, plastic, **kw)
        self.timings.add("assembly", t0)
        return d

    def _later(self, mixed):
        """B from ``mixed`` when first asked for (a solve's final state may be asked only once
        its result is out, :meth:`.reuse.Reuse.finish`), timed as the assembly of the solve
        that made it."""
        def B():
            t0 = time.perf_counter()
            try:
                return mixed()
            finally:
                self.timings.add("assembly", t0)
        return B

    def _factor(self, K):
        t0 = time.perf_counter()
        try:
            return self.backend.factor(K)
        finally:
            self.timings.add("factorization", t0)
            self.timings.count("factorization")

    def valid(self, x_new, x_old):
        """Reject steps that collapse or flip a triangle (docs/design.md §6)."""
        faces = self.shell.faces
        N_new, N_old = face_normals(x_new, faces), face_normals(x_old, faces)
        area_ratio = np.linalg.norm(N_new, axis=1) / np.linalg.norm(N_old, axis=1)
        return bool(np.all((N_new * N_old).sum(1) > 0) and np.all(area_ratio > 1e-3))

    def solve(self, x0, plastic, max_iters=None, cancel=None, need_sensitivity=True, give_up=None,
              chord=None):
        """Minimize from x0. Returns an :class:`EquilibriumResult`; the factor and B are for the
        final x when ``need_sensitivity`` (one extra assembly when the last step was not tiny),
        or for x before a last, settled step (:data:`SETTLED`; B is then computed on first use).
        ``give_up(x_next, decrement)``, called after each Newton direction that does not end the
        solve with the full-step iterate and the relative Newton decrement −g·dx / |E|, returns
        True to stop unconverged (a trial that would be thrown away anyway). ``chord``: the
        (factor, B) of a nearby equilibrium, tried first (:meth:`_chord`)."""
        if chord is not None:
            result = self._chord(x0, plastic, *chord)
            if result is not None:
                return result
        shell, dofs = self.shell, self.shell.dofs
        x = x0
        max_iters = self.max_iters if max_iters is None else max_iters
        converged = False
        project = False        # exact Newton; PSD-projected after a damped step (far from x̃)
        it = 0
        for it in range(1, max_iters + 1):
            if cancel is not None and cancel():
                break
            self.timings.count("newton")
            d = exact = None   # the last step's K, pieces and factor: freed before the next's
            d = self._derivatives(x, plastic, hessian=True, project=project)
            g = d["gradient"]
            dx, factor = self._direction(x, plastic, d, project)
            slope, E0 = g @ dx, d["energy"]
            if self._converged(dx, slope, E0):
                x = dofs.add(x, dx)
                converged = True
                break
            if give_up is not None and give_up(dofs.add(x, dx), -slope / max(abs(E0), 1e-300)):
                self.timings.count("given_up")
                break
            exact, factor = factor, None      # the exact K's factor, kept for a settled step
            step = 1.0
            accepted = False
            t0 = time.perf_counter()
            for _ in range(30):
                x_new = dofs.add(x, dx, step)
                if self.valid(x_new, x):
                    E = shell.energy(x_new, plastic)
                    # Roundoff allowance: near the minimum E is flat to machine precision.
                    if E <= E0 + 1e-4 * step * slope + 1e-13 * abs(E0):
                        accepted = True
                        break
                step *= 0.5
            self.timings.add("line_search", t0)
            log.debug("  newton %d: |dx| %.2e step %.3g E %.6e", it, np.abs(dx).max(), step if accepted else 0, E0)
            if not accepted:
                break
            x, project = x_new, step < 1.0
            if exact is not None and step == 1.0 and self._settles(dx, slope, E0, E):
                factor, converged = exact, True    # K and B of x before that last small step
                self.timings.count("settled")
                break
        result = EquilibriumResult(x, converged, it)
        if need_sensitivity and converged:
            # The sensitivity solve needs the exact K and B at x̃: those of the last Newton step
            # are, to within that negligible step; after a projected step, assemble them anew.
            if factor is not None:
                result.derivs, result.factor = {"B": self._later(d["mixed"])}, factor
            else:
                result.derivs = self._derivatives(x, plastic, hessian=True, mixed=True)
                result.factor = self._factor(result.derivs["K"])
        return result

    def _converged(self, dx, slope, energy):
        """Converged when the step is negligible or the relative Newton decrement is at most
        :data:`CONVERGED`."""
        return np.abs(dx).max() < self.xtol or -slope <= CONVERGED * abs(energy)

    @staticmethod
    def _settles(dx, slope, E0, E):
        """A full step dx from energy E0 to E that ends the solve (:data:`SETTLED`)."""
        return (np.abs(dx).max() <= SETTLED_STEP and -slope <= SETTLED * abs(E0)
                and abs(E0 - E + 0.5 * slope) <= -0.05 * slope)

    def _chord(self, x, plastic, factor, B):
        """x̃ from x by one step with the ``factor`` of K at a nearby equilibrium (a chord step:
        the gradient at x is assembled, no K), when that step passes Newton's convergence test
        or settles (its energy change matches the quadratic model, so that K is right along
        it); else None. A small drag's linear predictor lands there: the factorization and
        Hessian assembly of a Newton step are skipped. The result keeps that factor and ``B``
        as its sensitivity; they are the exact K and B of x̃ to within the distance of the two
        equilibria, and the outer loop's ratio test absorbs the difference."""
        d = self._derivatives(x, plastic, hessian=False)
        g, E0 = d["gradient"], d["energy"]
        dx = -factor.solve(g)
        slope, x_new = g @ dx, self.shell.dofs.add(x, dx)
        if not self.valid(x_new, x):
            return None
        if not self._converged(dx, slope, E0):
            t0 = time.perf_counter()
            settles = self._settles(dx, slope, E0, self.shell.energy(x_new, plastic))
            self.timings.add("line_search", t0)
            if not settles:
                return None
        self.timings.count("chord")
        return EquilibriumResult(x_new, True, 0, factor, {"B": B})

    def _direction(self, x, plastic, d, projected):
        """Newton direction for K of ``d`` and the exact K's factor (None when projected); falls
        back to the PSD-projected K (with a tiny shift) when the exact K is singular or gives no
        descent."""
        g = d["gradient"]
        if not projected:
            try:
                factor = self._factor(d["K"])
                dx = -factor.solve(g)
                if g @ dx < 0:
                    return dx, factor
            except SingularMatrix:
                pass
            d = self._derivatives(x, plastic, hessian=True, project=True)
        self.timings.count("projected_newton")
        Kp = d["K"]
        shift = 1e-8 * abs(Kp.diagonal()).max()
        return -self._factor(Kp + shift * sp.identity(Kp.shape[0], format="csr")).solve(g), None
