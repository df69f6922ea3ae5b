"""Outer problem: smooth plasticity that brings landmarks to their targets (paper Sec. 4.2; DESIGN §8).

    Φ(p, ρ) = |r|²,  r = [ √w_ℓ (x_ℓ(p, ρ) − d_ℓ) ;  √α L p ;  √β √D (p − p0) ]

``x(p, ρ)`` is the equilibrium x̃(p) moved by the rigid DoFs ρ of components the anchors do not
pin. Landmark weights are normalized to sum 1; L and D are area-weighted (``laplacian.py``).

Each iteration solves the Levenberg–Marquardt system ``(JᵀJ + μ D_μ) z = −Jᵀ r`` by preconditioned
CG. The landmark Jacobian ``G = −C K⁻¹ B`` is never formed: each CG product costs two solves with
the factor of K, and ``A + μ D_μ`` (A = αLᵀL + βD) preconditions, so CG needs at most
rank(G) + 1 products. A trial step runs an equilibrium solve warm-started from the linear
predictor ``x̃ − K⁻¹ B z``; μ adapts to the ratio of actual to predicted decrease.
"""

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .backend import SingularMatrix
from .equilibrium import Equilibrium
from .laplacian import bias_weights, plastic_laplacian
from .plasticity import identity_plasticity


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

    def __init__(self, problem, settings, backend, timings):
        self.pb, self.settings, self.backend, self.timings = problem, settings, backend, timings
        rest = problem.shell.rest
        self.L = plastic_laplacian(rest, problem.X)
        self.D = bias_weights(rest)
        self.p0 = identity_plasticity(len(rest.faces)).ravel()
        s = settings
        self.A = (s.alpha * (self.L.T @ self.L) + s.beta * sp.diags(self.D)).tocsr()
        self.eq = Equilibrium(problem.shell, backend, timings, max_iters=s.max_newton)
        self._precond = {}

    # -- residual ------------------------------------------------------------------------------

    def positions(self, x, motions):
        """Equilibrium moved by the rigid DoFs: the output positions (n, 3)."""
        out = x.copy()
        for group, motion in zip(self.pb.rigid, motions):
            out[group.vertices] = group.apply(x[group.vertices], motion)
        return out

    def residual(self, p, x, motions):
        pb, s = self.pb, self.settings
        y = self.positions(x, motions)
        r_l = pb.sqrt_w[:, None] * (y[pb.landmarks] - pb.targets)
        r_L = np.sqrt(s.alpha) * (self.L @ p)
        r_b = np.sqrt(s.beta * self.D) * (p - self.p0)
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
        Cq = sp.diags(Sw) @ sp.block_diag(list(blocks), format="csr") @ pb.C
        return Cq.tocsr(), Sw[:, None] * Jr.reshape(3 * k, -1)

    def _preconditioner(self, mu):
        """Factor of A + μ' D with μ' = μ rounded to a half decade: CG absorbs the difference, and
        the factor is reused while μ stays within the same half decade."""
        key = round(2 * np.log10(mu))
        if key not in self._precond:
            if len(self._precond) >= 3:
                self._precond.pop(next(iter(self._precond)))
            t0 = time.perf_counter()
            self._precond[key] = self.backend.factor((self.A + 10 ** (key / 2) * sp.diags(self.D)).tocsc())
            self.timings.add("factor_regularizer", t0)
            self.timings.count("factor_regularizer")
        return self._precond[key]

    def step(self, state, residual, mu, cancel):
        """Damped GN step by PCG: (z_p, z_rigid, predicted decrease, predictor dy) or None if cancelled."""
        s, pb = self.settings, self.pb
        Kf, B = state.factor, state.B
        Cq, Jr = self._landmark_operators(state)
        r_l, r_L, r_b = residual
        n_p, n_r = len(self.p0), pb.n_rigid
        sa, sb = np.sqrt(s.alpha), np.sqrt(s.beta * self.D)
        P = self._preconditioner(mu)
        t0 = time.perf_counter()

        def J_l(z):
            dy = -Kf.solve(B @ z[:n_p])
            return Cq @ dy + Jr @ z[n_p:], dy

        def J_lT(u):
            return np.concatenate([-(B.T @ Kf.solve(Cq.T @ u)), Jr.T @ u])

        def H(z):
            out = J_lT(J_l(z)[0])
            out[:n_p] += self.A @ z[:n_p] + mu * self.D * z[:n_p]
            out[n_p:] += mu * z[n_p:]
            return out

        grad = J_lT(r_l)
        grad[:n_p] += sa * (self.L.T @ r_L) + sb * r_b
        Pr = np.linalg.inv(Jr.T @ Jr + mu * np.eye(n_r))

        def precond(v):
            return np.concatenate([P.solve(v[:n_p]), Pr @ v[n_p:]])

        z, iters = _pcg(H, -grad, precond, s.cg_tolerance, s.cg_max_iters, cancel)
        self.timings.count("cg", iters)
        if z is None:
            return None
        Jz, dy = J_l(z)
        zp = z[:n_p]
        model = (r_l + Jz, r_L + sa * (self.L @ zp), r_b + sb * zp)
        self.timings.add("linear_solves", t0)
        return zp, z[n_p:], self.objective(residual) - self.objective(model), dy

    def equilibrium(self, p, x_start, max_iters=None, cancel=None):
        """Converged equilibrium (with factor and B) for p, or None."""
        plastic = self.pb.shell.forms(p.reshape(-1, 6), derivatives=True)
        try:
            result = self.eq.solve(x_start, plastic, max_iters=max_iters, cancel=cancel)
        except (SingularMatrix, FloatingPointError):
            result = None
        return result if result is not None and result.converged else None

    # -- main loop -----------------------------------------------------------------------------

    def initial_motions(self, x):
        """Identity, or the shape-matching fit of each free component's landmarks (``prealign``)."""
        pb = self.pb
        motions = []
        for g, group in enumerate(pb.rigid):
            mine = pb.landmark_group == g
            if self.settings.prealign:
                motions.append(group.fit(x[pb.landmarks[mine]], pb.targets[mine], pb.weights[mine]))
            else:
                motions.append((np.eye(3), np.zeros(3)))
        return motions

    def run(self, p, x_start, progress, cancel, clock):
        """Iterate from p. Returns (state, history, stop_reason, converged, cancelled)."""
        s, pb = self.settings, self.pb
        eq = self.equilibrium(p, x_start, cancel=cancel)
        if eq is None:
            if cancel():
                return None, [], "cancelled", False, True
            raise ArithmeticError("the starting shape has no elastic equilibrium (Newton did not converge)")
        motions = self.initial_motions(eq.x)
        state = State(p, eq, motions)
        res = self.residual(p, state.x, motions)
        phi = self.objective(res)
        history = [self._report(0, state, res, phi, 0.0, clock)]
        progress(history[-1], self.positions(state.x, motions))
        mu, nu = s.damping, 2.0
        for index in range(1, s.max_iters + 1):
            if self._landmarks_reached(history[-1]):
                return state, history, "landmarks reached", True, False
            accepted = False
            while not accepted:
                if cancel():
                    return state, history, "cancelled", False, True
                if mu > 1e12:
                    return state, history, "no further decrease", True, False
                step = self.step(state, res, mu, cancel)
                if step is None:
                    return state, history, "cancelled", False, True
                zp, zr, pred, dy = step
                if pred <= 0:
                    mu, nu = mu * nu, nu * 2
                    continue
                p_new = state.p + zp
                motions_new, col = [], 0
                for group, motion in zip(pb.rigid, state.motions):
                    motions_new.append(group.update(motion, zr[col:col + group.size]))
                    col += group.size
                x_pred = pb.dofs.add(state.x, dy)
                if not self.eq._valid(x_pred, state.x):
                    x_pred = state.x
                eq = self.equilibrium(p_new, x_pred, max_iters=s.trial_newton, cancel=cancel)
                if eq is None:
                    if cancel():
                        return state, history, "cancelled", False, True
                    mu, nu = mu * nu, nu * 2
                    continue
                res_new = self.residual(p_new, eq.x, motions_new)
                phi_new = self.objective(res_new)
                rho = (phi - phi_new) / pred
                if rho <= 1e-4:
                    mu, nu = mu * nu, nu * 2
                    continue
                accepted = True
                mu *= max(1 / 3, 1 - (2 * rho - 1) ** 3)
                nu = 2.0
            decrease = (phi - phi_new) / max(phi, 1e-300)
            state = State(p_new, eq, motions_new)
            res, phi = res_new, phi_new
            history.append(self._report(index, state, res, phi, float(np.abs(zp).max()), clock))
            progress(history[-1], self.positions(state.x, state.motions))
            if decrease < s.tolerance or phi <= 1e-16 * history[0].objective:
                return state, history, "objective converged", True, False
        if self._landmarks_reached(history[-1]):
            return state, history, "landmarks reached", True, False
        return state, history, "iteration cap", False, False

    def _landmarks_reached(self, it):
        return it.landmark_max * self.pb.to_diag100 <= self.settings.landmark_tolerance

    def _report(self, index, state, res, phi, step, clock):
        pb = self.pb
        d = np.linalg.norm(self.positions(state.x, state.motions)[pb.landmarks] - pb.targets, axis=1) * pb.scale
        return Iteration(index, phi, float(np.sqrt((d ** 2).mean())), float(d.max()), step, clock())
