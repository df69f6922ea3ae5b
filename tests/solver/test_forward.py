"""Exact-answer checks of the forward model: plastic forms -> elastic equilibrium (docs/design.md §3-6)."""

import numpy as np
import pytest

from plastic_deform.solver.equilibrium import Equilibrium, rigid_gauge
from plastic_deform.solver.gauss_newton import Timings
from plastic_deform.solver.backend import get_backend
from plastic_deform.solver.plasticity import identity_plasticity
from plastic_deform.solver.shell import Dofs, Shell

from solver_meshes import grid, icosphere, topology


def build(X, F, thickness=0.02, anchors=()):
    topo = topology(F, len(X))
    verts = np.arange(len(X))
    pins, _ = rigid_gauge(X, verts, X[np.asarray(anchors, int)])
    fixed = np.zeros((len(X), 3), bool)
    fixed[list(anchors)] = True
    frames = {}
    for v, (frame, axes) in pins.items():
        frames[v] = frame
        fixed[v] |= axes
    shell = Shell(X, topo, Dofs(len(X), fixed, frames), thickness, 0.3)
    return shell, Equilibrium(shell, get_backend(), Timings(), max_iters=80)


def aligned_error(x, target):
    """Max vertex distance after the best rigid alignment of x onto target."""
    cx, ct = x.mean(0), target.mean(0)
    U, _, Vt = np.linalg.svd((x - cx).T @ (target - ct))
    R = Vt.T @ np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
    return np.abs((x - cx) @ R.T + ct - target).max()


def flat_grid():
    X, F = grid(7, bump=0.0, jitter=0.3)
    X[:, 2] = 0.0
    return X, F


def uniform_stretch(m, lam):
    p = identity_plasticity(m)
    p[:, 0] = p[:, 2] = lam
    return p


def test_rest_state_is_a_zero_energy_equilibrium():
    X, F = grid(6, bump=0.3, jitter=0.2)
    shell, eq = build(X, F)
    plastic = shell.forms(identity_plasticity(len(F)))
    d = shell.derivatives(X, plastic, hessian=False)
    assert abs(d["energy"]) < 1e-25
    assert np.abs(d["gradient"]).max() < 1e-14
    result = eq.solve(X, plastic)
    assert result.converged and np.abs(result.x - X).max() < 1e-12


def test_equal_rotations_leave_energy_and_force_zero():
    X, F = grid(6, bump=0.3, jitter=0.2)
    shell, _ = build(X, F)
    p = identity_plasticity(len(F))
    p[:, 3:] = [0.4, -0.7, 0.2]
    d = shell.derivatives(X, shell.forms(p), hessian=False)
    assert abs(d["energy"]) < 1e-25 and np.abs(d["gradient"]).max() < 1e-13


@pytest.mark.parametrize("lam", [0.6, 1.5, 2.0])
def test_flat_uniform_stretch_gives_exactly_the_scaled_mesh(lam):
    X, F = flat_grid()
    shell, eq = build(X, F)
    plastic = shell.forms(uniform_stretch(len(F), lam))
    result = eq.solve(X, plastic)
    assert result.converged
    assert aligned_error(result.x, lam * X) < 1e-9


def test_flat_constant_physical_stretch_gives_that_linear_map():
    X, F = flat_grid()
    shell, eq = build(X, F)
    A = np.array([[1.6, 0.3], [0.3, 0.8]])                  # SPD stretch in world xy
    B = shell.rest.B                                           # (m, 3, 2) face frames in 3D
    U = np.swapaxes(B, 1, 2)[:, :, :2] @ A @ B[:, :2, :]       # U_t = B_tᵀ A B_t
    p = identity_plasticity(len(F))
    p[:, :3] = np.stack([U[:, 0, 0], U[:, 0, 1], U[:, 1, 1]], 1)
    result = eq.solve(X, shell.forms(p))
    target = X.copy()
    target[:, :2] = X[:, :2] @ A.T
    assert result.converged and aligned_error(result.x, target) < 1e-9


def test_curved_uniform_stretch_approaches_scaled_mesh_as_thickness_decreases():
    X, F = icosphere(2)
    X = X * [1.0, 0.8, 0.6]                                   # an ellipsoid: no symmetry shortcut
    errors = []
    for h in [0.2, 0.05, 0.0125]:
        shell, eq = build(X, F, thickness=h)
        result = eq.solve(X, shell.forms(uniform_stretch(len(F), 1.5)))
        assert result.converged
        errors.append(aligned_error(result.x, 1.5 * X))
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 0.1 * errors[0]


def test_a_settled_newton_solve_passes_the_convergence_test_it_skips(monkeypatch):
    """A last small Newton step that matches its quadratic model ends the solve without the
    confirming assembly (a live drag: a slightly changed plastic state, from the last
    equilibrium): the result passes the Newton-decrement test there anyway (checked with a fresh
    K), matches the fully confirmed solve, and needs fewer Newton steps."""
    from plastic_deform.solver import equilibrium

    X, F = grid(7, bump=0.3, jitter=0.2)
    rng = np.random.default_rng(3)
    p = identity_plasticity(len(F))
    p[:, :3] += 0.01 * rng.standard_normal((len(F), 3))
    nudged = p + 2e-7 * rng.standard_normal(p.shape)
    runs = []
    for settled in (equilibrium.SETTLED, 0.0):
        monkeypatch.setattr(equilibrium, "SETTLED", settled)
        shell, eq = build(X, F, anchors=[0, 6, 48])
        start = eq.solve(X, shell.forms(p)).x
        eq.timings.clear()
        plastic = shell.forms(nudged)
        result = eq.solve(start, plastic)
        assert result.converged
        runs.append((result, dict(eq.timings)))
    (fast, t_fast), (full, t_full) = runs
    assert t_fast.get("settled_count", 0) == 1 and "settled_count" not in t_full
    assert t_fast["newton_count"] < t_full["newton_count"]
    d = shell.derivatives(fast.x, plastic)
    g = d["gradient"]
    assert g @ np.linalg.solve(d["K"].toarray(), g) <= 2e-10 * abs(d["energy"])
    gap = np.abs(fast.x - full.x).max()
    assert gap <= 1e-9 * np.linalg.norm(np.ptp(X, axis=0)), gap
    # B comes on first use (a solve's final state needs it only for the next solve), and it is
    # B at x̃ to within that last step.
    assert callable(fast.derivs["B"])
    B_fast, B_x = fast.derivs["B"]().toarray(), shell.derivatives(fast.x, plastic, mixed=True)["B"].toarray()
    assert np.abs(B_fast - B_x).max() <= 1e-5 * np.abs(B_x).max()


@pytest.mark.parametrize("nudge", [2e-7, 3e-2])
def test_a_chord_step_with_a_nearby_factor_ends_the_solve_only_at_the_equilibrium(nudge):
    """A slightly changed plastic state (a live drag) is at its equilibrium after one step with
    the factor of K at the last one: no K is assembled or factored, and the result passes the
    Newton-decrement test with a fresh K and matches Newton's. A larger change is not: Newton
    runs from the same start and ends where it ends without the chord."""
    X, F = grid(7, bump=0.3, jitter=0.2)
    rng = np.random.default_rng(3)
    p = identity_plasticity(len(F))
    p[:, :3] += 0.01 * rng.standard_normal((len(F), 3))
    nudged = p + nudge * rng.standard_normal(p.shape)
    shell, eq = build(X, F, anchors=[0, 6, 48])
    last = eq.solve(X, shell.forms(p))
    plastic = shell.forms(nudged)
    newton = eq.solve(last.x, plastic)
    eq.timings.clear()
    result = eq.solve(last.x, plastic, chord=(last.factor, "B at the last equilibrium"))
    assert result.converged
    chord = nudge < 1e-3
    assert eq.timings.get("chord_count", 0) == chord
    assert ("factorization_count" in eq.timings) != chord
    if chord:
        assert result.factor is last.factor and result.derivs["B"] == "B at the last equilibrium"
    d = shell.derivatives(result.x, plastic)
    g = d["gradient"]
    assert g @ np.linalg.solve(d["K"].toarray(), g) <= 2e-10 * abs(d["energy"])
    gap = np.abs(result.x - newton.x).max()
    assert gap <= 1e-9 * np.linalg.norm(np.ptp(X, axis=0)), gap
