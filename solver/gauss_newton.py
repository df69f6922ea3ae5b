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
"""

import copy
import logging
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.linalg import cho_factor, cho_solve

from .factorization import SingularMatrix
from .equilibrium import Equilibrium
from .errors import SolverError
from .laplacian import bias_weights, plastic_laplacian
from .locality import SPREAD
from .plasticity import identity_plasticity
from .reuse import fingerprint

log = logging.getLogger(__name__)

PHI_FLOOR = 1e-20     # Φ of a normalized mesh below which only round-off is left
STILL = 1e-6          # a step that would move no vertex more than this (diagonal 1) once the
                      # landmarks are reached is not taken: the shape is final
FROZEN = 1e8          # bias on frozen DoFs in A: P⁻¹ then barely couples them to the free ones
THINNING_NEWTON = 20  # Newton steps for the equilibrium of a thinner shell: it converges in ~8
                      # (bunny), or creeps along a buckling mode (the tube: 60 steps, 22 s, fails)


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
        self.p, self.x, self.factor, self.B = p, eq.x, eq.factor, eq.derivs["B"]
        self.motions = motions


class _SplitFactor:
    """Factor of a regularizer-shaped (6m x 6m) matrix: stretch and rotation DoFs do not couple
    (L transports U among stretches and θ among rotations), and the three rotation components
    share one scalar m x m block. Factoring 3m + m unknowns instead of 6m saves most of the
    time and memory."""

    def __init__(self, backend, P):
        m = P.shape[0] // 6
        self.s = (6 * np.arange(m)[:, None] + np.arange(3)).ravel()
        self.t = 6 * np.arange(m) + 3
        self.stretch = backend.factor(P[self.s][:, self.s])
        self.rotation = backend.factor(P[self.t][:, self.t])

    def solve(self, b):
        """P⁻¹ b for b (6m,) or (6m, c)."""
        out = np.empty_like(b)
        out[self.s] = self.stretch.solve(b[self.s])
        m = len(self.t)
        theta = b.reshape(m, 6, -1)[:, 3:]                       # (m, 3, c): 3c right-hand sides
        out.reshape(m, 6, -1)[:, 3:] = self.rotation.solve(theta.reshape(m, -1)).reshape(theta.shape)
        return out


@dataclass
class Step:
    """A GN/LM step z = (zp, zr) with its predicted displacement dy = -K⁻¹B zp and linear model
    r + τ Jz of the residual; :meth:`scaled` shortens it along the same direction."""
    zp: np.ndarray
    zr: np.ndarray
    dy: np.ndarray
    residual: tuple
    Jz: tuple

    def predicted_decrease(self, tau=1.0):
        model = sum(float((r + tau * j) @ (r + tau * j)) for r, j in zip(self.residual, self.Jz))
        return GaussNewton.objective(self.residual) - model

    def scaled(self, tau):
        return Step(tau * self.zp, tau * self.zr, tau * self.dy, self.residual,
                    tuple(tau * j for j in self.Jz))


def _block_diagonal(blocks):
    """CSR matrix (3k x 3k) with the (k, 3, 3) ``blocks`` on its diagonal."""
    k = len(blocks)
    rows = np.repeat(np.arange(3 * k), 3)
    cols = (3 * np.arange(k)[:, None, None] + np.zeros((1, 3, 1), np.int64)
            + np.arange(3)[None, None, :]).ravel()
    return sp.csr_matrix((blocks.ravel(), (rows, cols)), shape=(3 * k, 3 * k))


def _pcg(H, b, precond, tol, max_iters, cancel):
    """Preconditioned CG for SPD H; stops at |r| <= tol |b| or max_iters (truncated Newton)."""
    x = np.zeros_like(b)
    r = b.copy()
    z = precond(r)
    d = z.copy()
    rz = r @ z
    b_norm = np.linalg.norm(b)
    for it in range(1, max_iters + 1):
        if cancel():
            return None, it
        Hd = H(d)
        curvature = d @ Hd
        if curvature <= 0:
            break
        a = rz / curvature
        x += a * d
        r -= a * Hd
        if np.linalg.norm(r) <= tol * b_norm:
            break
        z = precond(r)
        rz, rz_old = r @ z, rz
        d = z + (rz / rz_old) * d
    return x, it


class GaussNewton:
    """The outer Levenberg–Marquardt / Gauss-Newton loop over (p, rigid motions)."""

    #: Landmark rows (3 per landmark) up to which a step may form J explicitly (see the module
    #: docstring). It does once the last implicit step took more CG products than J has rows:
    #: forming J costs a K solve and a preconditioner solve per row, each product two K solves.
    explicit_rows = 48

    def __init__(self, problem, settings, backend, timings, reuse):
        self.pb, self.settings, self.backend, self.timings = problem, settings, backend, timings
        rest = problem.shell.rest
        self.p0 = identity_plasticity(len(rest.faces)).ravel()
        self._reuse, self._metric_key = reuse, (problem.shell_key, settings.resolved("damping_l2"))
        self.L, self.D, self.LtL, self.M = reuse.get("metric", self._metric_key, self._metric)
        self.where = where = problem.locality
        self.free = where.free_dofs
        self.D_held = self.D * np.repeat(where.held, 6) + FROZEN * self.D * ~self.free
        self._locality_key = fingerprint(where.distance, where.radii, where.held, where.frozen)
        self.alpha, self.beta, self.spread = settings.alpha, settings.resolved("beta"), 1.0
        self._set_regularizer()
        self.eq = Equilibrium(problem.shell, backend, timings, max_iters=settings.max_newton)
        # The last solve's final equilibrium (with its factor and B): a warm start from that
        # solve's result begins exactly there, so its first Newton solve is skipped.
        self._last = reuse.get("final", (problem.shell_key, backend.name), dict)
        self._implicit_cg = 0                 # CG products of the last implicit step

    def _metric(self):
        """Plastic Laplacian L, bias weights D, LᵀL and the damping metric M."""
        rest = self.pb.shell.rest
        L, D = plastic_laplacian(rest, self.pb.X), bias_weights(rest)
        LtL = (L.T @ L).tocsr()
        # LM damping metric: the smoothness norm plus the L2 norm (Settings.damping_l2: a little
        # in grow mode, for the modes L does not see, so uniform growth stays cheap; dominant in
        # edit mode, so damped steps stay near where the landmarks pull).
        return L, D, LtL, (LtL + self.settings.resolved("damping_l2") * sp.diags(D)).tocsr()

    def _set_regularizer(self):
        """A = αLᵀL + diag(β D_r + D_h) for the α, β and spread in use (continuation changes
        them); D_r = D · relaxed(spread)."""
        relaxed = np.repeat(self.where.relaxed(self.spread), 6)
        self.bias = self.beta * self.D * relaxed + self.D_held
        self.A = (self.alpha * self.LtL + sp.diags(self.bias)).tocsr()
        # Factors of A + μ M per μ decade, kept for the next solve at the same α and bias.
        self._precond = self._reuse.get(
            "regularizer", (self._metric_key, self.backend.name, self.alpha, self.beta,
                            self.spread, self._locality_key), dict)

    def set_alpha(self, alpha):
        """Smoothness weight in use; lowered during the solve while landmarks are not reached."""
        self.alpha = alpha
        self._set_regularizer()

    def set_bias(self, beta, spread):
        """Bias in use and the spread of its cheap region (``edit`` mode relaxes both while
        landmarks are not reached)."""
        self.beta, self.spread = beta, spread
        self._set_regularizer()

    # -- residual ------------------------------------------------------------------------------

    def positions(self, x, motions):
        """Equilibrium moved by the rigid DoFs: the output positions (n, 3)."""
        out = x.copy()
        for group, motion in zip(self.pb.rigid, motions):
            out[group.vertices] = group.apply(x[group.vertices], motion)
        return out

    def residual(self, p, x, motions):
        pb = self.pb
        y = self.positions(x, motions)
        r_l = pb.sqrt_w[:, None] * (y[pb.landmarks] - pb.targets)
        r_L = np.sqrt(self.alpha) * (self.L @ p)
        r_b = np.sqrt(self.bias * self.free) * (p - self.p0)
        return r_l.ravel(), r_L, r_b

    @staticmethod
    def objective(residual):
        return float(sum(r @ r for r in residual))

    # -- linearization -----------------------------------------------------------------------

    def _landmark_operators(self, state):
        """√w-scaled Cq = blockdiag(Q_ℓ) C (3k x n_free) and rigid Jacobian (3k x n_rigid)."""
        pb = self.pb
        k = len(pb.landmarks)
        blocks = np.tile(np.eye(3), (k, 1, 1))
        Jr = np.zeros((k, 3, pb.n_rigid))
        col = 0
        for g, (group, motion) in enumerate(zip(pb.rigid, state.motions)):
            mine = pb.landmark_group == g
            blocks[mine] = motion[0]
            Jr[mine, :, col:col + group.size] = group.jacobian(state.x[pb.landmarks[mine]], motion)
            col += group.size
        Sw = np.repeat(pb.sqrt_w, 3)
        Cq = sp.diags(Sw) @ _block_diagonal(blocks) @ pb.C
        return Cq.tocsr(), Sw[:, None] * Jr.reshape(3 * k, -1)

    def _preconditioner(self, mu):
        """Factor of A + μ' M with μ' = μ rounded to a decade: CG absorbs the difference, and the
        factor is reused while μ stays within the same decade."""
        key = round(np.log10(mu))
        if key not in self._precond:
            if len(self._precond) >= 2:
                self._precond.pop(next(iter(self._precond)))
            t0 = time.perf_counter()
            self._precond[key] = _SplitFactor(self.backend, (self.A + 10.0 ** key * self.M).tocsr())
            self.timings.add("factor_regularizer", t0)
            self.timings.count("factor_regularizer")
        return self._precond[key]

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
        grad[:n_p] += np.sqrt(self.alpha) * (self.L.T @ r_L) + np.sqrt(self.bias * self.free) * r_b
        grad[:n_p] *= self.free
        return grad

    @staticmethod
    def _woodbury(P, mu, J, n_p):
        """v ↦ (D + JᵀJ)⁻¹ v with D = blockdiag(P, μ I) on (n_p + rigid) unknowns, by Woodbury:
        D⁻¹ − W (I + J W)⁻¹ J D⁻¹, W = D⁻¹Jᵀ."""
        W = np.vstack([P.solve(np.ascontiguousarray(J[:, :n_p].T)), J[:, n_p:].T / mu])
        S = cho_factor(np.eye(len(J)) + J @ W)

        def apply(v):
            w = np.concatenate([P.solve(v[:n_p]), v[n_p:] / mu])
            return w - W @ cho_solve(S, J @ w)
        return apply

    def step(self, state, residual, mu, cancel):
        """Damped GN step by PCG (a :class:`Step`), or None if cancelled."""
        s, pb = self.settings, self.pb
        Kf, B = state.factor, state.B
        Cq, Jr = self._landmark_operators(state)
        r_l, r_L, r_b = residual
        n_p, n_r = len(self.p0), pb.n_rigid
        sa, sb = np.sqrt(self.alpha), np.sqrt(self.bias * self.free)
        free = np.concatenate([self.free, np.ones(n_r, bool)])
        P = self._preconditioner(mu)
        t0 = time.perf_counter()
        explicit = Cq.shape[0] <= self.explicit_rows and Cq.shape[0] < self._implicit_cg
        if explicit:
            J = np.hstack([-(B.T @ Kf.solve(Cq.T.toarray())).T, Jr]) * free  # (3k, 6m + n_rigid)
            J_l, J_lT = J.__matmul__, J.T.__matmul__
            woodbury = self._woodbury(P, mu, J, n_p)
            precond = lambda v: woodbury(v) * free  # noqa: E731
        else:
            J_l = lambda z: Cq @ -Kf.solve(B @ z[:n_p]) + Jr @ z[n_p:]  # noqa: E731
            J_lT = self._landmark_transpose(state, Cq, Jr)
            Pr = np.linalg.inv(Jr.T @ Jr + mu * np.eye(n_r))
            precond = lambda v: np.concatenate([P.solve(v[:n_p]), Pr @ v[n_p:]]) * free  # noqa: E731

        def H(z):
            # Frozen DoFs stay 0 in every CG iterate: their rows are masked out here and in the
            # gradient and preconditioner (A's large diagonal there keeps P⁻¹ close to the
            # inverse of the free block).
            out = J_lT(J_l(z))
            out[:n_p] += self.A @ z[:n_p] + mu * (self.M @ z[:n_p])
            out[n_p:] += mu * z[n_p:]
            return out * free

        grad = self.gradient(state, residual, J_lT)
        z, iters = _pcg(H, -grad, precond, s.cg_tolerance, s.cg_max_iters, cancel)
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

    def equilibrium(self, p, x_start, max_iters=None, cancel=None):
        """Converged equilibrium (with factor and B) for p, or None."""
        plastic = self.pb.shell.forms(p.reshape(-1, 6), derivatives=True)
        try:
            result = self.eq.solve(x_start, plastic, max_iters=max_iters, cancel=cancel)
        except (SingularMatrix, FloatingPointError):
            result = None
        return result if result is not None and result.converged else None

    # -- main loop -----------------------------------------------------------------------------

    def _kept_state(self, p, x_start):
        """The kept final state if it is for this p and shell and x_start is its shape (to
        round-off: a warm start passes the result's vertices back), else None."""
        kept = self._last.get("final")
        if kept is None:
            return None
        thickness, state = kept
        if (thickness == self.pb.shell.thickness and np.array_equal(p, state.p)
                and np.abs(self.positions(state.x, state.motions) - x_start).max() <= 1e-12):
            self.timings.count("kept_equilibrium")
            return state
        return None

    def keep(self, state):
        """Keep ``state`` (with its factor) for a warm start from this solve's result."""
        self._last["final"] = (self.pb.shell.thickness, state)

    def initial_equilibrium(self, p, x_start, cancel):
        """x̃(p) from x_start; when Newton cannot get there directly (a warm start far from the
        rest shape), follow p0 + t (p − p0) with adaptive t steps."""
        eq = self.equilibrium(p, x_start, cancel=cancel)
        t, dt, x = 0.0, 0.25, x_start
        while eq is None and not cancel() and dt >= 1 / 64:
            t_try = min(1.0, t + dt)
            trial = self.equilibrium(self.p0 + t_try * (p - self.p0), x, cancel=cancel)
            if trial is None:
                dt /= 2
                continue
            t, x, dt = t_try, trial.x, 2 * dt
            if t == 1.0:
                eq = trial
        return eq

    def initial_motions(self, x, start=None):
        """``start`` (default: identities), then the shape-matching fit of each free component's
        landmarks on top of it (``prealign``)."""
        pb = self.pb
        start = start or [(np.eye(3), np.zeros(3))] * len(pb.rigid)
        if not self.settings.prealign:
            return list(start)
        motions = []
        for g, (group, (Q0, t0)) in enumerate(zip(pb.rigid, start)):
            mine = pb.landmark_group == g
            moved = group.apply(x[pb.landmarks[mine]], (Q0, t0))
            Q, t = group.fit(moved, pb.targets[mine], pb.weights[mine])
            motions.append((Q @ Q0, Q @ t0 + t))  # the fit composed after start (same origin)
        return motions

    def run(self, p, x_start, progress, cancel, clock):
        """Iterate from p. Returns (state, history, stop_reason, converged, cancelled)."""
        s, pb = self.settings, self.pb
        state = self._kept_state(p, x_start)
        if state is not None:
            state = copy.copy(state)
            state.motions = self.initial_motions(state.x, state.motions)
        else:
            eq = self.initial_equilibrium(p, x_start, cancel)
            if eq is None:
                if cancel():
                    return None, [], "cancelled", False, True
                raise SolverError("no elastic equilibrium for the starting plastic state "
                                  "(Newton did not converge); try again without the warm start")
            state = State(p, eq, self.initial_motions(eq.x))
        motions = state.motions
        res = self.residual(p, state.x, motions)
        phi = self.objective(res)
        history = [self._report(0, state, res, phi, 0.0, clock)]
        progress(history[-1], self.positions(state.x, motions))
        if self._done(history[-1], phi):                  # e.g. a warm start with the same targets
            return state, history, "landmarks reached", True, False
        mu, reach = s.damping, s.max_displacement
        for index in range(1, s.max_iters + 1):
            final = self._landmarks_reached(history[-1]) and not self._thinner()
            while True:
                if cancel():
                    return state, history, "cancelled", False, True
                if mu > 1e12:
                    return state, history, "no further decrease", True, False
                step = self.step(state, res, mu, cancel)
                if step is None:
                    return state, history, "cancelled", False, True
                moved = max(np.abs(step.dy).max(initial=0.0), np.abs(step.zr).max(initial=0.0))
                if final and moved <= STILL:
                    return state, history, "landmarks reached", True, False
                if moved > reach:
                    # Trust region on the predicted displacement: shorten the step rather than
                    # pay an equilibrium solve for a move the linearization cannot carry.
                    step = step.scaled(reach / moved)
                    moved = reach
                pred = step.predicted_decrease()
                if pred <= 1e-14 * phi:                   # stationary: nothing left to gain
                    return state, history, "objective converged", True, False
                zp, zr, dy = step.zp, step.zr, step.dy
                p_new = state.p + zp
                motions_new, col = [], 0
                for group, motion in zip(pb.rigid, state.motions):
                    motions_new.append(group.update(motion, zr[col:col + group.size]))
                    col += group.size
                x_pred = pb.dofs.add(state.x, dy)
                if not self.eq.valid(x_pred, state.x):
                    x_pred = state.x
                eq = self.equilibrium(p_new, x_pred, max_iters=s.trial_newton, cancel=cancel)
                if eq is None:
                    if cancel():
                        return state, history, "cancelled", False, True
                    log.debug("mu %.2e moved %.3f: trial equilibrium failed", mu, moved)
                    mu, reach, final = mu * 4, 0.5 * moved, False
                    continue
                res_new = self.residual(p_new, eq.x, motions_new)
                phi_new = self.objective(res_new)
                rho = (phi - phi_new) / pred
                log.debug("mu %.2e moved %.3f pred %.3e rho %.3f newton %d", mu, moved, pred, rho, eq.iterations)
                if rho <= 1e-4:
                    mu, reach, final = mu * 4, 0.5 * moved, False  # short steps prove nothing
                    continue
                if rho > 0.75:
                    mu, reach = mu / 3, min(2 * reach, s.max_displacement)
                elif rho < 0.25:
                    mu *= 2
                break
            decrease = (phi - phi_new) / max(phi, 1e-300)
            state = State(p_new, eq, motions_new)
            res, phi = res_new, phi_new
            history.append(self._report(index, state, res, phi, float(np.abs(zp).max()), clock))
            progress(history[-1], self.positions(state.x, state.motions))
            reached = self._landmarks_reached(history[-1])
            if self._done(history[-1], phi):
                return state, history, "landmarks reached", True, False
            tiny = phi <= 1e-16 * history[0].objective
            if decrease < s.continuation or tiny:
                # Continuation: a thick shell and a large α find the smooth, global deformation
                # (e.g. uniform growth) without buckling on the way; when progress stalls, the
                # shell is thinned toward `thickness`, then α lowered until the landmarks are
                # reached (down to `alpha_min`).
                changed = self._continue(state, reached, cancel)
                if changed is not None:
                    state = changed
                    res = self.residual(state.p, state.x, state.motions)
                    phi = self.objective(res)
                    continue
                if reached or tiny or decrease < s.tolerance:
                    return state, history, "landmarks reached" if reached else "objective converged", True, False
        if self._landmarks_reached(history[-1]):
            return state, history, "landmarks reached", True, False
        return state, history, "iteration cap", False, False

    def resume(self, alpha, thickness, beta=None, spread=None):
        """Continue a previous solve's continuation (warm start): its α, β, spread and shell
        thickness."""
        if alpha is not None:
            self.set_alpha(min(max(alpha, self.settings.alpha_min), self.alpha))
        if self._relaxes() and (beta is not None or spread is not None):
            beta = self.beta if beta is None else min(max(beta, self.settings.beta_min), self.beta)
            self.set_bias(beta, max(spread or 1.0, 1.0))
        if thickness is not None:
            shell = self.pb.shell
            shell.set_thickness(min(max(thickness, self.pb.thickness), shell.thickness))

    def _relaxes(self):
        """``edit`` mode: the bias is relaxed while landmarks are not reached."""
        return self.settings.mode == "edit"

    def _thinner(self):
        return self.pb.shell.thickness > self.pb.thickness

    def _continue(self, state, reached, cancel):
        """Next continuation stage: a thinner shell, else, while landmarks are not reached, a
        lower α, then (``edit``) a wider cheap region and a weaker bias. Returns the state to go
        on from, or None when there is no stage left."""
        s, shell = self.settings, self.pb.shell
        while self._thinner():
            h_old = shell.thickness
            shell.set_thickness(max(h_old / 2, self.pb.thickness))
            eq = self.equilibrium(state.p, state.x, max_iters=THINNING_NEWTON, cancel=cancel)
            if eq is not None:
                log.debug("thickness -> %.2e", shell.thickness)
                return State(state.p, eq, state.motions)
            shell.set_thickness(h_old)              # buckles when thinner: keep this shell
            self.pb.thickness = h_old
            self.pb.messages.append(f"shell kept at thickness {h_old:.4g}: a thinner one found no equilibrium")
        if reached:
            return None
        if self.alpha > s.alpha_min:
            self.set_alpha(max(self.alpha / 10, s.alpha_min))
            log.debug("alpha -> %.1e", self.alpha)
            return state
        if self._relaxes():
            # The least plastic change that reaches the landmarks: let it spread farther from
            # the pull, then weaken the bias, only while they are not reached.
            if not self.where.covers(self.spread):
                self.set_bias(self.beta, self.spread * SPREAD)
                log.debug("spread -> %g", self.spread)
                return state
            if self.beta > s.beta_min:
                self.set_bias(max(self.beta / 10, s.beta_min), self.spread)
                log.debug("beta -> %.1e", self.beta)
                return state
        return None

    def _done(self, it, phi):
        """Nothing left to do: landmarks reached on the final shell and Φ at round-off level
        (Φ is scale-free: the mesh is normalized), or the landmarks met exactly."""
        return (self._landmarks_reached(it) and not self._thinner()
                and (phi <= PHI_FLOOR or it.landmark_max * self.pb.to_diag100 <= 1e-9))

    def _landmarks_reached(self, it):
        return it.landmark_max * self.pb.to_diag100 <= self.settings.landmark_tolerance

    def _report(self, index, state, res, phi, step, clock):
        pb = self.pb
        d = np.linalg.norm(self.positions(state.x, state.motions)[pb.landmarks] - pb.targets, axis=1) * pb.scale
        return Iteration(index, phi, float(np.sqrt((d ** 2).mean())), float(d.max()), step, clock())
