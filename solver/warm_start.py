"""Where the outer loop starts: the equilibrium x̃(p) of the starting plastic state and the
starting rigid motions (docs/design.md §8).

A warm start resumes from a previous solve's :class:`~.api.PlasticState`. If that state is the
very result of the last solve on this shell, its final equilibrium (with the factor of K and B)
was kept (:func:`keep`, under :func:`kept_key`) and the first equilibrium solve is skipped;
otherwise Newton finds x̃(p) from the warm start's vertices (:func:`initial_equilibrium`).
"""

import numpy as np

from .reuse import fingerprint

#: Name of the kept final state in a :class:`~.reuse.Reuse`.
KEPT = "final"


def kept_key(shell_key, backend, thickness, p, vertices):
    """The inputs a final state is valid for: the shell (``NormalizedProblem.shell_key``), the backend
    (its factor), the thickness h, p (6m,) and the vertices (n, 3) the solve returned, exactly;
    None without vertices (a warm start that does not say where it is)."""
    if vertices is None:
        return None
    return fingerprint(shell_key, backend, float(thickness), np.asarray(p, np.float64),
                       np.asarray(vertices, np.float64))


def find(reuse, key):
    """The kept final state for ``key`` (:func:`kept_key`), or None."""
    return None if key is None else reuse.find(KEPT, key)


def keep(reuse, key, state):
    """Keep ``state`` for a warm start from the result it produced (``key``)."""
    reuse.keep(KEPT, key, state)


def initial_equilibrium(equilibrium, p0, p, x_start, cancel):
    """x̃(p) from ``x_start`` (n, 3), or None; when Newton cannot get there directly (a warm
    start far from the rest shape), follow p0 + t (p − p0) with adaptive t steps.
    ``equilibrium(p, x, cancel)``: the converged equilibrium for p from x, or None."""
    eq = equilibrium(p, x_start, cancel)
    t, dt, x = 0.0, 0.25, x_start
    while eq is None and not cancel() and dt >= 1 / 64:
        t_try = min(1.0, t + dt)
        trial = equilibrium(p0 + t_try * (p - p0), x, cancel)
        if trial is None:
            dt /= 2
            continue
        t, x, dt = t_try, trial.x, 2 * dt
        if t == 1.0:
            eq = trial
    return eq


def initial_motions(problem, prealign, x, start=None):
    """Rigid motions [(Q, t)] of the free components to start from: ``start`` (default:
    identities), then, with ``prealign``, the shape-matching fit of each component's landmarks
    at positions ``x`` (n, 3) composed after it."""
    pb = problem
    start = start or [(np.eye(3), np.zeros(3))] * len(pb.rigid)
    if not prealign:
        return list(start)
    motions = []
    for g, (group, (Q0, t0)) in enumerate(zip(pb.rigid, start)):
        mine = pb.landmark_group == g
        moved = group.apply((pb.W @ x)[mine], (Q0, t0))
        Q, t = group.fit(moved, pb.targets[mine], pb.weights[mine])
        motions.append((Q @ Q0, Q @ t0 + t))  # the fit composed after start (same origin)
    return motions
