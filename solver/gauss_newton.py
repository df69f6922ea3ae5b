"""Outer problem: smooth plasticity that brings landmarks to their targets (paper Sec. 4.2; docs/design.md §8).

    Φ(p, ρ) = |r|²,  r = [ √w_ℓ (x_ℓ(p, ρ) − d_ℓ) ;  √α L p ;  √(β D_r + D_h) (p − p0) ]

``x(p, ρ)`` is the equilibrium x̃(p) moved by the rigid DoFs ρ of components the anchors do not
pin. Landmark weights are normalized to sum 1; L and D are area-weighted (``laplacian.py``);
D_r = D · relaxed and D_h = D · held carry the per-face bias of ``locality.py``, and the DoFs of
frozen faces are left out of every step (they stay at p0).

Each iteration solves the Levenberg–Marquardt system ``(JᵀJ + μ D_μ) z = −Jᵀ r`` by preconditioned
CG, with ``A + μ D_μ`` (A = αLᵀL + βD) as preconditioner, so CG needs at most rank(G) + 1
products. With many landmarks the landmark Jacobian ``G = −C K⁻¹ B`` is never formed: each CG
product costs two solves with the factor of K. With few, G (3k rows) is formed by one solve with
3k right-hand sides; products are then matvecs, and Woodbury on the preconditioner inverts
``JᵀJ + A + μ' D_μ`` (μ' = μ rounded to a decade), so CG needs fewer products. A trial step runs an
equilibrium solve warm-started from the linear predictor ``x̃ − K⁻¹ B z``; μ adapts to the ratio
of actual to predicted decrease.

The pieces beside this loop: :mod:`.step_control` (the LM step's linear algebra and the trust
region), :mod:`.continuation` (the schedule of thickness, α, spread and β) and
:mod:`.warm_start` (the starting equilibrium and motions, the kept final state).
"""

import copy
import logging
import time
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
import scipy.sparse as sp

from . import warm_start
from .continuation import first_stage, relaxed
from .equilibrium import CONVERGED, Equilibrium
from .errors import SolverError
from .factorization import SingularMatrix
from .laplacian import bias_weights, plastic_laplacian
from .plasticity import identity_plasticity
from .reuse import fingerprint
from .step_control import SplitFactor, Step, TrustRegion, objective, pcg, woodbury

log = logging.getLogger(__name__)

PHI_FLOOR = 1e-20     # Φ of a normalized mesh below which only round-off is left
STILL = 1e-6          # a step that would move no vertex more than this (diagonal 1) once the
                      # landmarks are reached is not taken: the shape is final
FROZEN = 1e8          # bias on frozen DoFs in A: P⁻¹ then barely couples them to the free ones
EXPLICIT_CG_TOLERANCE = 1e-6  # CG's relative residual when J is formed (products are cheap)
QUADRATIC = 1e-2      # relative Newton decrement −g·dx / |E| below which x + dx is x̃ to within
                      # about 1% of the trial's ratio ρ: a trial with ρ ≤ 0 there is given up
CREEP = 0.6           # decrement ratio per Newton step at or above which, twice running below
                      # QUADRATIC, a trial equilibrium creeps along a soft mode of the shell
                      # instead of converging quadratically (see creeps())
THINNING_NEWTON = 20  # Newton steps for the equilibrium of a thinner shell: one that converges
                      # does so in a few; one creeping along a buckling mode would fail anyway,
                      # and the thicker shell is kept instead


@dataclass
class Iteration:
    """One accepted Gauss-Newton iteration (index 0 is the starting state)."""
    index: int
    objective: float
    landmark_rms: float      # mesh units
    landmark_max: float      # mesh units
    step: float              # max |Δp| of the accepted step
    seconds: float           # wall time since the solve started

    def as_dict(self):
        return dict(index=self.index, objective=self.objective, landmark_rms=self.landmark_rms,
                    landmark_max=self.landmark_max, step=self.step, seconds=self.seconds)


class Timings(dict):
    """Accumulated seconds per phase, and counts (keys ending in ``_count``)."""

    def add(self, key, since):
        now = time.perf_counter()
        self[key] = self.get(key, 0.0) + now - since
        return now

    def count(self, key, n=1):
        self[key + "_count"] = self.get(key + "_count", 0) + n


class State:
    """p (6m,), equilibrium x̃ (n, 3) in the gauge frame, rigid motions [(Q, t)], K's factor and B at x̃."""

    def __init__(self, p, eq, motions):
        self.p, self.x, self.factor, self._B = p, eq.x, eq.factor, eq.derivs["B"]
        self.motions = motions

    @property
    def B(self):
        """B at x̃; a settled equilibrium computes it on first use."""
        if callable(self._B):
            self._B = self._B()
        return self._B


class Stop(str, Enum):
    """Why :meth:`GaussNewton.run` stopped (the value is the report's ``stop_reason``)."""
    REACHED = "landmarks reached"
    CONVERGED = "objective converged"          # stationary, or too little progress per iteration
    NO_DECREASE = "no further decrease"        # every trial failed until μ or the reach ran out
    ITERATION_CAP = "iteration cap"
    CANCELLED = "cancelled"

    @property
    def converged(self):
        return self in (Stop.REACHED, Stop.CONVERGED, Stop.NO_DECREASE)


@dataclass
class RunResult:
    """What :meth:`GaussNewton.run` ends with: the last accepted ``state`` (None if cancelled
    before the first equilibrium), the accepted ``iterations``, why it stopped, the
    continuation ``stage`` reached and the ``messages`` it has for the user."""
    state: State
    iterations: list
    stop: Stop
    stage: object
    messages: list = field(default_factory=list)

    @property
    def converged(self):
        return self.stop.converged

    @property
    def cancelled(self):
        return self.stop is Stop.CANCELLED


@dataclass
class _Accepted:
    """A trial step that decreased Φ: the new state, its residual and Φ, the step."""
    state: State
    residual: tuple
    phi: float
    step: Step


def creeps(decrements, max_iters):
    """Whether a Newton solve with relative decrements −g·dx / |E| (one per step, latest last)
    will not converge in its ``max_iters`` steps: near x̃ (the last three below
    :data:`QUADRATIC`) Newton converges quadratically, and a decrement that kept at least
    :data:`CREEP` of its value in each of the last two steps, extrapolated at that rate over
    the steps left, stays above :data:`~.equilibrium.CONVERGED`: the solve creeps along a soft
    mode."""
    d = decrements[-3:]
    if len(d) < 3 or max(d) > QUADRATIC or min(d) <= 0.0:   # ≤ 0: K indefinite there
        return False
    rates = d[1] / d[0], d[2] / d[1]
    if min(rates) < CREEP:
        return False
    return d[2] * min(rates[1], 1.0) ** (max_iters - len(decrements)) > CONVERGED


def _block_diagonal(blocks):
    """CSR matrix (3k x 3k) with the (k, 3, 3) ``blocks`` on its diagonal."""
    k = len(blocks)
    rows = np.repeat(np.arange(3 * k), 3)
    cols = (3 * np.arange(k)[:, None, None] + np.zeros((1, 3, 1), np.int64)
            + np.arange(3)[None, None, :]).ravel()
    return sp.csr_matrix((blocks.ravel(), (rows, cols)), shape=(3 * k, 3 * k))


class GaussNewton:
    """The outer Levenberg–Marquardt / Gauss-Newton loop over (p, rigid motions), in the
    continuation :class:`~.continuation.Stage` set by :meth:`enter`."""

    #: Landmark rows (3 per landmark) up to which a step may form J explicitly (see the module
    #: docstring). It does once the last implicit step took more CG products than J has rows:
    #: forming J costs a K solve and a preconditioner solve per row, each product two K solves.
    explicit_rows = 48

    def __init__(self, problem, settings, backend, timings, reuse):
        self.pb, self.settings, self.backend, self.timings = problem, settings, backend, timings
        rest = problem.shell.rest
        self.p0 = identity_plasticity(len(rest.faces)).ravel()
        self._reuse = reuse
        self._metric_key = fingerprint(problem.shell_key)
        self.L, self.D, self.LtL = reuse.get("metric", self._metric_key, self._metric)
        # LM damping metric M = LᵀL + diag(D_l2): the smoothness norm plus the L2 norm
        # (Settings.damping_l2: a little in grow mode, for the modes L does not see, so uniform
        # growth stays cheap; dominant in edit mode, so damped steps stay near where the
        # landmarks pull). Kept as LᵀL and a diagonal, like A: one matrix of LᵀL's pattern.
        self.damping_l2 = settings.resolved("damping_l2")
        self.D_l2 = self.damping_l2 * self.D
        self.where = where = problem.locality
        self.free = where.free_dofs
        self.D_held = self.D * np.repeat(where.held, 6) + FROZEN * self.D * ~self.free
        self._locality_key = fingerprint(where.distance, where.radii, where.held, where.frozen,
                                         where.near)
        self.eq = Equilibrium(problem.shell, backend, timings, max_iters=settings.max_newton)
        self.stage = None
        self.enter(first_stage(settings, problem.thickness_start, problem.thickness))
        self._implicit_cg = 0                 # CG products of the last implicit step
        self._chords = False                  # trials try a chord step first (a warm start's run)
        timings.count("discarded_newton", 0)  # Newton steps of trials thrown away (reported as 0 too)

    def _metric(self):
        """Plastic Laplacian L, bias weights D and LᵀL."""
        rest = self.pb.shell.rest
        L, D = plastic_laplacian(rest, self.pb.X), bias_weights(rest)
        return L, D, (L.T @ L).tocsr()

    def enter(self, stage):
        """Iterate in ``stage`` from now on: its shell thickness and the regularizer
        A = αLᵀL + diag(bias), bias = β D_r + D_h, D_r = D · relaxed(spread)."""
        old, self.stage = self.stage, stage
        if old is None or stage.thickness != old.thickness:
            self.eq = self.eq.on(self.pb.shell.with_thickness(stage.thickness))
        if old is None or (stage.alpha, stage.beta, stage.spread) != (old.alpha, old.beta, old.spread):
            cheap = np.repeat(self.where.relaxed(stage.spread), 6)
            self.bias = stage.beta * self.D * cheap + self.D_held

    def _regularizer_terms(self, mu):
        """(c, d) with A + μ M = c LᵀL + diag(d): c = α + μ, d = bias + μ D_l2 (6m,)."""
        return self.stage.alpha + mu, self.bias + mu * self.D_l2

    def regularizer(self, mu):
        """A + μ M (6m x 6m, CSR): the LM system's matrix without the landmark term."""
        c, d = self._regularizer_terms(mu)
        return (c * self.LtL + sp.diags(d)).tocsr()

    # -- residual ------------------------------------------------------------------------------

    def positions(self, x, motions):
        """Equilibrium moved by the rigid DoFs: the output positions (n, 3)."""
        out = x.copy()
        for group, motion in zip(self.pb.rigid, motions):
            out[group.vertices] = group.apply(x[group.vertices], motion)
        return out

    def residual(self, p, x, motions):
        """r = (r_ℓ (3k,), r_L (6m,), r_b (6m,)) of the module docstring at (p, x̃, motions)."""
        pb = self.pb
        y = self.positions(x, motions)
        r_l = pb.sqrt_w[:, None] * (pb.W @ y - pb.targets)
        r_L = np.sqrt(self.stage.alpha) * (self.L @ p)
        r_b = np.sqrt(self.bias * self.free) * (p - self.p0)
        return r_l.ravel(), r_L, r_b

    objective = staticmethod(objective)

    # -- linearization -----------------------------------------------------------------------

    def _landmark_operators(self, state):
        """√w-scaled Cq = blockdiag(Q_ℓ) C (3k x n_free) and rigid Jacobian (3k x n_rigid)."""
        pb = self.pb
        k = pb.W.shape[0]
        blocks = np.tile(np.eye(3), (k, 1, 1))
        Jr = np.zeros((k, 3, pb.n_rigid))
        col = 0
        for g, (group, motion) in enumerate(zip(pb.rigid, state.motions)):
            mine = pb.landmark_group == g
            blocks[mine] = motion[0]
            Jr[mine, :, col:col + group.size] = group.jacobian((pb.W @ state.x)[mine], motion)
            col += group.size
        Sw = np.repeat(pb.sqrt_w, 3)
        Cq = sp.diags(Sw) @ _block_diagonal(blocks) @ pb.C
        return Cq.tocsr(), Sw[:, None] * Jr.reshape(3 * k, -1)

    def _preconditioner(self, mu):
        """Factor of A + μ' M with μ' = μ rounded to a decade: CG absorbs the difference, and the
        factor is reused while μ stays within the same decade (and in the next solve at the same
        α and bias)."""
        decade = round(np.log10(mu))
        st = self.stage
        key = fingerprint(self._metric_key, self.damping_l2, self.backend.name, st.alpha, st.beta,
                          st.spread, self._locality_key, decade)

        def build():
            t0 = time.perf_counter()
            factor = SplitFactor(self.backend, self.regularizer(10.0 ** decade))
            self.timings.add("factor_regularizer", t0)
            self.timings.count("factor_regularizer")
            return factor
        return self._reuse.get("regularizer", key, build)

    def _without_uniform_rotation(self, z, n_p):
        """z with the equal rotation of all faces of each part (area-weighted mean δθ) taken
        out. Rotating every face of a part by one rotation leaves its shape unchanged (docs/design.md §3):
        the part's orientation belongs to its anchors or rigid DoFs, and truncated CG can leave a
        component there that nothing penalizes when β = 0. That gauge is δθ_t = J_l(θ_t)⁻¹ ω;
        a uniform δθ matches it at θ = 0 only, but it is the one the smoothness metric leaves
        free, and the one CG drifts along."""
        comp, area = self.pb.face_component, self.pb.shell.rest.area
        z = z.copy()
        theta = z[:n_p].reshape(-1, 6)[:, 3:]
        total = np.bincount(comp, weights=area)
        for k in range(3):
            theta[:, k] -= (np.bincount(comp, weights=area * theta[:, k]) / total)[comp]
        return z

    @staticmethod
    def _landmark_transpose(state, Cq, Jr):
        """u ↦ J_ℓᵀ u = [−Bᵀ K⁻¹ Cqᵀ u ; Jrᵀ u] (one adjoint solve)."""
        return lambda u: np.concatenate([-(state.B.T @ state.factor.solve(Cq.T @ u)), Jr.T @ u])

    def gradient(self, state, residual, J_lT=None):
        """Jᵀ r = ½ ∇Φ over (p, rigid DoFs), with the implicit-function Jacobian dx̃/dp = −K⁻¹B."""
        J_lT = J_lT or self._landmark_transpose(state, *self._landmark_operators(state))
        r_l, r_L, r_b = residual
        grad = J_lT(r_l)
        n_p = len(self.p0)
        grad[:n_p] += np.sqrt(self.stage.alpha) * (self.L.T @ r_L) + np.sqrt(self.bias * self.free) * r_b
        grad[:n_p] *= self.free
        return grad

    def step(self, state, residual, mu, cancel):
        """Damped GN step by PCG (a :class:`Step`), or None if cancelled."""
        s, pb = self.settings, self.pb
        Kf, B = state.factor, state.B
        Cq, Jr = self._landmark_operators(state)
        r_l, r_L, r_b = residual
        n_p, n_r = len(self.p0), pb.n_rigid
        sa, sb = np.sqrt(self.stage.alpha), np.sqrt(self.bias * self.free)
        free = np.concatenate([self.free, np.ones(n_r, bool)])
        P = self._preconditioner(mu)
        t0 = time.perf_counter()
        explicit = Cq.shape[0] <= self.explicit_rows and Cq.shape[0] < self._implicit_cg
        if explicit:
            J = np.hstack([-(B.T @ Kf.solve(Cq.T.toarray())).T, Jr]) * free  # (3k, 6m + n_rigid)
            J_l, J_lT = J.__matmul__, J.T.__matmul__
            low_rank = woodbury(P, mu, J, n_p)
            precond = lambda v: low_rank(v) * free  # noqa: E731
        else:
            J_l = lambda z: Cq @ -Kf.solve(B @ z[:n_p]) + Jr @ z[n_p:]  # noqa: E731
            J_lT = self._landmark_transpose(state, Cq, Jr)
            Pr = np.linalg.inv(Jr.T @ Jr + mu * np.eye(n_r))
            precond = lambda v: np.concatenate([P.solve(v[:n_p]), Pr @ v[n_p:]]) * free  # noqa: E731

        c, d = self._regularizer_terms(mu)

        def H(z):
            # Frozen DoFs stay 0 in every CG iterate: their rows are masked out here and in the
            # gradient and preconditioner (A's large diagonal there keeps P⁻¹ close to the
            # inverse of the free block).
            out = J_lT(J_l(z))
            zp = z[:n_p]
            out[:n_p] += c * (self.LtL @ zp) + d * zp
            out[n_p:] += mu * z[n_p:]
            return out * free

        grad = self.gradient(state, residual, J_lT)
        # An implicit product costs two K solves: the step is solved inexactly (truncated
        # Gauss-Newton; the trust region absorbs it). With J formed a product is two matvecs.
        tol = min(s.cg_tolerance, EXPLICIT_CG_TOLERANCE) if explicit else s.cg_tolerance
        z, iters = pcg(H, -grad, precond, tol, s.cg_max_iters, cancel)
        self.timings.count("cg", iters)
        if explicit:
            self.timings.count("explicit_jacobian")
        else:
            self._implicit_cg = iters
        if z is None:
            return None

        def as_step(z):
            zp, zr = z[:n_p], z[n_p:]
            dy = -Kf.solve(B @ zp)
            return Step(zp, zr, dy, residual, (Cq @ dy + Jr @ zr, sa * (self.L @ zp), sb * zp))

        # With frozen faces, rotating the free ones alike bends them against the frozen: not a gauge.
        step = as_step(self._without_uniform_rotation(z, n_p) if self.free.all() else z)
        if step.predicted_decrease() <= 0:
            # At large plastic rotations a uniform δθ is not the gauge (see
            # _without_uniform_rotation) and the model sees it: keep the CG step as it is.
            self.timings.count("uniform_rotation_kept")
            step = as_step(z)
        self.timings.add("linear_solves", t0)
        return step

    def equilibrium(self, p, x_start, max_iters=None, cancel=None, eq=None, give_up=None,
                    chord=None):
        """Converged equilibrium (with factor and B) for p from x_start, or None; ``eq``: the
        :class:`~.equilibrium.Equilibrium` to use (default: on the current stage's shell);
        ``give_up`` and ``chord`` as in :meth:`.Equilibrium.solve`."""
        plastic = self.pb.shell.forms(p.reshape(-1, 6))
        try:
            result = (eq or self.eq).solve(x_start, plastic, max_iters=max_iters, cancel=cancel,
                                           give_up=give_up, chord=chord)
        except (SingularMatrix, FloatingPointError):
            result = None
        return result if result is not None and result.converged else None

    # -- main loop -----------------------------------------------------------------------------

    def run(self, p, x_start, progress, cancel, clock, kept=None):
        """Iterate from p (6m,) and positions x_start (n, 3) in the current stage, or from the
        ``kept`` final state of an earlier solve (:mod:`.warm_start`). ``progress(iteration,
        positions)`` after each accepted iteration; ``cancel()`` True stops. Returns a
        :class:`RunResult`; raises SolverError when p has no equilibrium."""
        s = self.settings
        messages = []

        def stop(why):
            return RunResult(state, history, why, self.stage, messages)

        # A warm start (a live drag, a bake's next frame) tries a chord step first in its trials
        # while they pass with it: its targets are near the last ones, and so is x̃.
        self._chords = kept is not None
        state, history = self._start(p, x_start, kept, cancel), []
        if state is None:
            return stop(Stop.CANCELLED)
        res = self.residual(p, state.x, state.motions)
        phi = self.objective(res)
        history.append(self._report(0, state, res, phi, 0.0, clock))
        progress(history[-1], self.positions(state.x, state.motions))
        if self._done(history[-1], phi):                  # e.g. a warm start with the same targets
            return stop(Stop.REACHED)
        trust = TrustRegion(s.damping, s.max_displacement, s.max_displacement)
        for index in range(1, s.max_iters + 1):
            final = self._landmarks_reached(history[-1]) and not self.stage.thinner
            trial, trust = self._trial(state, res, phi, trust, final, cancel)
            if isinstance(trial, Stop):
                return stop(trial)
            decrease = (phi - trial.phi) / max(phi, 1e-300)
            state, res, phi = trial.state, trial.residual, trial.phi
            history.append(self._report(index, state, res, phi, float(np.abs(trial.step.zp).max()), clock))
            progress(history[-1], self.positions(state.x, state.motions))
            reached = self._landmarks_reached(history[-1])
            if self._done(history[-1], phi) or (reached and self._bias_lowered()):
                return stop(Stop.REACHED)
            tiny = phi <= 1e-16 * history[0].objective
            if decrease < s.continuation or tiny or self._approach_stalls(history, reached):
                stage, changed, notes = self._next_stage(state, reached, cancel)
                self.enter(stage)
                messages += notes
                if changed is not None:
                    state = changed
                    res = self.residual(state.p, state.x, state.motions)
                    phi = self.objective(res)
                    continue
                if reached or tiny or decrease < s.tolerance:
                    return stop(Stop.REACHED if reached else Stop.CONVERGED)
        return stop(Stop.REACHED if self._landmarks_reached(history[-1]) else Stop.ITERATION_CAP)

    def _start(self, p, x_start, kept, cancel):
        """The state to iterate from: ``kept`` with its motions fitted again, else x̃(p) from
        x_start. None if cancelled."""
        if kept is not None:
            self.timings.count("kept_equilibrium")
            state = copy.copy(kept)
            state.motions = self.initial_motions(state.x, state.motions)
            return state
        eq = warm_start.initial_equilibrium(
            lambda q, x, c: self.equilibrium(q, x, cancel=c), self.p0, p, x_start, cancel)
        if eq is None:
            if cancel():
                return None
            raise SolverError("no elastic equilibrium for the starting plastic state "
                              "(Newton did not converge); try again without the warm start")
        return State(p, eq, self.initial_motions(eq.x))

    def initial_motions(self, x, start=None):
        """Starting rigid motions at positions x (:func:`.warm_start.initial_motions`)."""
        return warm_start.initial_motions(self.pb, self.settings.prealign, x, start)

    def _trial(self, state, res, phi, trust, final, cancel):
        """Steps from ``state``, shortened and damped by the trust region until one decreases Φ
        (an :class:`_Accepted`), or the reason to stop (a :class:`Stop`); with the trust region
        to go on with. ``final``: the landmarks are reached on the final shell, so a step that
        barely moves the shape is not worth taking."""
        s, pb = self.settings, self.pb
        rejected = False
        while True:
            if cancel():
                return Stop.CANCELLED, trust
            if trust.exhausted:
                return Stop.NO_DECREASE, trust
            step = self.step(state, res, trust.mu, cancel)
            if step is None:
                return Stop.CANCELLED, trust
            if final and step.moved <= STILL:
                return Stop.REACHED, trust
            step, moved = trust.clip(step)
            pred = step.predicted_decrease()
            if pred <= 1e-14 * phi:
                # Nothing left to gain: stationary, unless rejected trials shrank the step to this.
                return (Stop.NO_DECREASE if rejected else Stop.CONVERGED), trust
            p_new = self.symmetric(state.p + step.zp)
            motions_new, col = [], 0
            for group, motion in zip(pb.rigid, state.motions):
                motions_new.append(group.update(motion, step.zr[col:col + group.size]))
                col += group.size
            x_pred = pb.dofs.add(state.x, step.dy)
            if not self.eq.valid(x_pred, state.x):
                x_pred = state.x
            newton = self.timings.get("newton_count", 0)
            chord = (state.factor, state.B) if self._chords else None
            eq = self.equilibrium(p_new, x_pred, max_iters=s.trial_newton, cancel=cancel,
                                  give_up=self._hopeless(p_new, motions_new, phi, pred),
                                  chord=chord)
            self._chords = self._chords and eq is not None and eq.iterations == 0
            if eq is None:
                if cancel():
                    return Stop.CANCELLED, trust
                log.debug("mu %.2e reach %.3f moved %.3f: trial equilibrium failed", trust.mu,
                          trust.reach, moved)
                self.timings.count("discarded_newton", self.timings["newton_count"] - newton)
                trust, final, rejected = trust.rejected(moved), False, True
                continue
            res_new = self.residual(p_new, eq.x, motions_new)
            phi_new = self.objective(res_new)
            rho = (phi - phi_new) / pred
            log.debug("mu %.2e reach %.3f moved %.3f pred %.3e rho %.3f newton %d", trust.mu,
                      trust.reach, moved, pred, rho, eq.iterations)
            if not trust.accepts(rho):
                self.timings.count("discarded_newton", self.timings["newton_count"] - newton)
                trust, final, rejected = trust.rejected(moved), False, True
                continue
            return _Accepted(State(p_new, eq, motions_new), res_new, phi_new, step), trust.accepted(rho)

    def _hopeless(self, p, motions, phi, pred):
        """``give_up`` for the trial equilibrium of p: once its Newton iterations are close to x̃
        (:data:`QUADRATIC`), Φ at the next iterate says whether the trial will decrease Φ; one
        that will not is rejected without converging it, and so is one that :func:`creeps` (it
        would fail at ``trial_newton``). (Trials whose Newton iterations stall far from x̃ are
        not given up: some of them snap through to the equilibrium a bent shell must pass to go
        on, and stopping them leaves the solve stuck before the snap.)"""
        decrements = []

        def give_up(x_next, decrement):
            decrements.append(decrement)
            if decrement > QUADRATIC:
                return False
            if creeps(decrements, self.settings.trial_newton):
                self.timings.count("creeping")
                return True
            rho = (phi - self.objective(self.residual(p, x_next, motions))) / pred
            log.debug("    estimated rho %.3f at decrement %.1e", rho, decrement)
            return rho <= 0.0
        return give_up

    def prepare_next(self, state):
        """What a warm start from ``state`` (the next live drag) does first: B at x̃, and the
        regularizer's factor of this stage at the starting damping."""
        state.B
        self._preconditioner(self.settings.damping)

    def symmetric(self, p):
        """p (6m,) projected onto the mirror-symmetric states when the solve is symmetric
        (removes the round-off and buckling that would break the symmetry)."""
        mirror = self.pb.mirror
        return p if mirror is None else mirror.symmetric_plastic(p.reshape(-1, 6)).ravel()

    def _next_stage(self, state, reached, cancel):
        """The next continuation stage (:mod:`.continuation`) from ``state``: a thinner shell
        with its equilibrium, else, while the landmarks are not reached, lower weights. Returns
        (stage, state to go on from or None when no stage is left, messages)."""
        stage, notes = self.stage, []
        while stage.thinner:
            thinner = stage.halved()
            eq = self.equilibrium(state.p, state.x, max_iters=THINNING_NEWTON, cancel=cancel,
                                  eq=self.eq.on(self.pb.shell.with_thickness(thinner.thickness)))
            if eq is not None:
                log.debug("thickness -> %.2e", thinner.thickness)
                return thinner, State(state.p, eq, state.motions), notes
            notes.append(f"shell kept at thickness {stage.thickness:.4g}: a thinner one found no equilibrium")
            stage = stage.kept_at(stage.thickness)    # buckles when thinner: keep this shell
        nxt = None if reached else relaxed(stage, self.settings, self.where.covers)
        if nxt is None:
            return stage, None, notes
        log.debug("stage -> %s", nxt)
        return nxt, state, notes

    def _done(self, it, phi):
        """Nothing left to do: landmarks reached on the final shell and Φ at round-off level
        (Φ is scale-free: the mesh is normalized), or the landmarks met exactly."""
        return (self._landmarks_reached(it) and not self.stage.thinner
                and (phi <= PHI_FLOOR or it.landmark_max * self.pb.to_diag100 <= 1e-9))

    def _bias_lowered(self):
        """In a stage whose β is below the settings' (on the final shell), reaching the landmarks
        ends the solve: β is lowered only to reach them, and iterating on buys accuracy below
        the tolerance with plastic change the bias no longer prices (the Fig. 10 beetle: reached
        at landmark 0.092 and +32% volume, it went on to 0.075 and +51%)."""
        return not self.stage.thinner and self.stage.beta < self.settings.resolved("beta")

    def _landmarks_reached(self, it):
        return it.landmark_max * self.pb.to_diag100 <= self.settings.landmark_tolerance

    def _approach_stalls(self, history, reached):
        """A stage whose next one lowers β is done once an iteration brings the farthest landmark
        less than ``continuation`` closer, though Φ still decreases: β is lowered only to reach
        the landmarks, and what such a stage still gains is its own bias, given up in the next."""
        if reached or self.stage.thinner:
            return False
        nxt = relaxed(self.stage, self.settings, self.where.covers)
        if nxt is None or nxt.beta >= self.stage.beta:
            return False
        before, after = history[-2].landmark_max, history[-1].landmark_max
        return before - after < self.settings.continuation * before

    def _report(self, index, state, res, phi, step, clock):
        pb = self.pb
        d = np.linalg.norm(pb.W @ self.positions(state.x, state.motions) - pb.targets, axis=1) * pb.scale
        return Iteration(index, phi, float(np.sqrt((d ** 2).mean())), float(d.max()), step, clock())
