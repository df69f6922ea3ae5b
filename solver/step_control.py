"""Step control of the outer loop (docs/design.md §8): the Levenberg–Marquardt step and its
trust region.

The step z solves ``(JᵀJ + A + μ M) z = −Jᵀ r`` by preconditioned CG (:func:`pcg`), with a factor
of ``A + μ' M`` (:class:`SplitFactor`, μ' = μ rounded to a decade) as preconditioner, or its
Woodbury update by JᵀJ when J is formed (:func:`woodbury`). :class:`TrustRegion` adapts μ and the
largest predicted vertex move to the ratio ρ of actual to predicted decrease of Φ = |r|².
"""

from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import cho_factor, cho_solve


def objective(residual):
    """Φ = Σ |r_i|² of a residual made of blocks r_i."""
    return float(sum(r @ r for r in residual))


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
        return objective(self.residual) - model

    def scaled(self, tau):
        return Step(tau * self.zp, tau * self.zr, tau * self.dy, self.residual,
                    tuple(tau * j for j in self.Jz))

    @property
    def moved(self):
        """Largest predicted move of a vertex or rigid DoF."""
        return max(np.abs(self.dy).max(initial=0.0), np.abs(self.zr).max(initial=0.0))


@dataclass(frozen=True)
class TrustRegion:
    """LM damping μ and ``reach``, the largest predicted vertex move a step may make (diagonal
    1). A step is shortened to ``reach`` rather than paying an equilibrium solve for a move the
    linearization cannot carry."""
    mu: float
    reach: float
    max_reach: float

    #: μ beyond which no step decreases Φ: the solve stops there.
    MU_MAX = 1e12

    @property
    def exhausted(self):
        return self.mu > self.MU_MAX

    def clip(self, step):
        """``step`` shortened to move at most ``reach``, and how far it moves."""
        moved = step.moved
        if moved > self.reach:
            return step.scaled(self.reach / moved), self.reach
        return step, moved

    def rejected(self, moved):
        """After a step that moved ``moved`` and failed (no equilibrium, or ρ ≤ 1e-4: short steps
        prove nothing): more damping and half the reach."""
        return replace(self, mu=self.mu * 4, reach=0.5 * moved)

    def accepted(self, rho):
        """After an accepted step with ratio ρ: less damping and twice the reach if the model
        was good (ρ > 0.75), more damping if it was poor (ρ < 0.25)."""
        if rho > 0.75:
            return replace(self, mu=self.mu / 3, reach=min(2 * self.reach, self.max_reach))
        if rho < 0.25:
            return replace(self, mu=self.mu * 2)
        return self

    @staticmethod
    def accepts(rho):
        return rho > 1e-4


class SplitFactor:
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


def woodbury(P, mu, J, n_p):
    """v ↦ (D + JᵀJ)⁻¹ v with D = blockdiag(P, μ I) on (n_p + rigid) unknowns, by Woodbury:
    D⁻¹ − W (I + J W)⁻¹ J D⁻¹, W = D⁻¹Jᵀ."""
    W = np.vstack([P.solve(np.ascontiguousarray(J[:, :n_p].T)), J[:, n_p:].T / mu])
    S = cho_factor(np.eye(len(J)) + J @ W)

    def apply(v):
        w = np.concatenate([P.solve(v[:n_p]), v[n_p:] / mu])
        return w - W @ cho_solve(S, J @ w)
    return apply


def pcg(H, b, precond, tol, max_iters, cancel):
    """Preconditioned CG for SPD H; stops at |r| <= tol |b| or max_iters (truncated Newton).
    Returns (x, iterations), x None if cancelled."""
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
