"""The outer problem: ∇Φ through the implicit-function Jacobian against finite differences of Φ
(with tight equilibrium solves), and the split regularizer factorization."""

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from plastic_deform.solver import Settings
from plastic_deform.solver.api import prepare
from plastic_deform.solver.backend import PythonBackend
from plastic_deform.solver.gauss_newton import EXPLICIT_CG_TOLERANCE, State
from plastic_deform.solver.step_control import SplitFactor
from plastic_deform.solver.plasticity import identity_plasticity

from solver_meshes import grid

CASES = {
    "anchored": dict(landmarks=[20, 24], fixed=[0, 1, 2, 3, 4]),
    "free": dict(landmarks=[0, 4, 20, 24, 12], fixed=[]),         # rigid DoFs in the gradient
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_outer_gradient_matches_finite_differences(name):
    X, F = grid(5, bump=0.3, jitter=0.2)
    lm = np.array(CASES[name]["landmarks"])
    targets = X[lm] + np.random.default_rng(1).normal(scale=0.1, size=(len(lm), 3))
    settings = Settings(alpha=1e-3, beta=1e-3, thickness=0.05, prealign=False)
    setup = prepare(X, F, lm, targets, CASES[name]["fixed"], settings)
    gn, pb = setup.gn, setup.problem
    gn.eq.xtol = 1e-13
    rng = np.random.default_rng(2)
    p = (identity_plasticity(len(F)) + 0.05 * rng.standard_normal((len(F), 6))).ravel()
    eq = gn.equilibrium(p, pb.X)
    motions = [(np.eye(3), np.zeros(3)) for _ in pb.rigid]
    state = State(p, eq, motions)
    grad = 2 * gn.gradient(state, gn.residual(p, eq.x, motions))
    assert len(grad) == len(p) + pb.n_rigid

    def phi(z):
        q = p + z[:len(p)]
        moved, col = [], len(p)
        for group, motion in zip(pb.rigid, motions):
            moved.append(group.update(motion, z[col:col + group.size]))
            col += group.size
        e = gn.equilibrium(q, eq.x)
        return gn.objective(gn.residual(q, e.x, moved))

    h = 1e-6
    for _ in range(4):
        d = rng.standard_normal(len(grad))
        fd = (phi(h * d) - phi(-h * d)) / (2 * h)
        assert abs(fd - grad @ d) <= 1e-5 * abs(grad @ d) + 1e-9


def test_split_regularizer_factor_solves_the_full_system():
    X, F = grid(7, bump=0.3)
    setup = prepare(X, F, [48], [X[48] + [0, 0, 0.3]], fixed=list(range(7)), settings=Settings(beta=1e-3))
    P = setup.gn.regularizer(1e-3)
    b = np.random.default_rng(0).standard_normal(P.shape[0])
    x = SplitFactor(PythonBackend(), P).solve(b)
    np.testing.assert_allclose(x, spla.spsolve(P.tocsc(), b), rtol=1e-6, atol=1e-6 * np.abs(x).max())


@pytest.mark.parametrize("name", sorted(CASES))
def test_explicit_jacobian_step_equals_the_implicit_one(name):
    """Few landmarks: J formed by one multi-RHS solve, Woodbury preconditioner; same step as the
    matrix-free one, in fewer CG products (both solved to the explicit path's tolerance: the
    default truncates the matrix-free step sooner)."""
    X, F = grid(6, bump=0.3, jitter=0.2)
    lm = np.array(CASES[name]["landmarks"])
    targets = X[lm] + np.random.default_rng(3).normal(scale=0.2, size=(len(lm), 3))
    setup = prepare(X, F, lm, targets, CASES[name]["fixed"],
                    Settings(mode="grow", beta=1e-4, cg_tolerance=EXPLICIT_CG_TOLERANCE))
    gn, pb = setup.gn, setup.problem
    p = (identity_plasticity(len(F)) + 0.02 * np.random.default_rng(4).standard_normal((len(F), 6))).ravel()
    eq = gn.equilibrium(p, pb.X)
    state = State(p, eq, gn.initial_motions(eq.x))
    res = gn.residual(p, eq.x, state.motions)
    steps = {}
    for implicit_cg in (0, 10 ** 6):                 # 0: matrix-free; huge: explicit J
        gn._implicit_cg = implicit_cg
        before = dict(gn.timings)
        steps[implicit_cg] = (gn.step(state, res, 3e-4, lambda: False),
                              gn.timings["cg_count"] - before.get("cg_count", 0))
    (implicit, n_implicit), (explicit, n_explicit) = steps[0], steps[10 ** 6]
    assert gn.timings["explicit_jacobian_count"] == 1
    assert n_explicit < n_implicit, (n_explicit, n_implicit)
    scale = np.abs(implicit.zp).max()
    np.testing.assert_allclose(explicit.zp, implicit.zp, atol=1e-4 * scale)
    np.testing.assert_allclose(explicit.zr, implicit.zr, atol=1e-4 * max(np.abs(implicit.zr).max(initial=0), scale))
    np.testing.assert_allclose(explicit.dy, implicit.dy, atol=1e-4 * np.abs(implicit.dy).max())


def test_split_regularizer_factor_solves_many_right_hand_sides():
    X, F = grid(5, bump=0.3)
    setup = prepare(X, F, [24], [X[24] + [0, 0, 0.3]], fixed=list(range(5)), settings=Settings())
    P = setup.gn.regularizer(1e-2)
    b = np.random.default_rng(0).standard_normal((P.shape[0], 4))
    x = SplitFactor(PythonBackend(), P).solve(b)
    np.testing.assert_allclose(x, spla.spsolve(P.tocsc(), b), rtol=1e-6, atol=1e-6 * np.abs(x).max())


def test_steps_at_large_plastic_rotations_predict_a_decrease():
    """Taking the uniform δθ out of a CG step is only a gauge change at θ = 0. At plastic
    rotations of about a radian it can turn the step uphill in the model (the solve then stopped
    as if stationary); such steps are kept as CG gave them."""
    X, F = grid(6, bump=0.3, jitter=0.2)
    lm, fixed = np.array([20, 24]), [0, 1, 2, 3, 4]
    kept = 0
    for seed in range(12):
        rng = np.random.default_rng(seed)
        targets = X[lm] + rng.normal(scale=0.3, size=(len(lm), 3))
        setup = prepare(X, F, lm, targets, fixed, Settings(mode="grow"))
        gn, pb = setup.gn, setup.problem
        p = identity_plasticity(len(F))
        p[:, 3:] = rng.normal(size=3) + 0.3 * X[F].mean(1)[:, :1] * rng.normal(size=3)
        p = p.ravel()
        eq = gn.equilibrium(p, pb.X)
        state = State(p, eq, gn.initial_motions(eq.x))
        step = gn.step(state, gn.residual(p, eq.x, state.motions), 1e-4, lambda: False)
        assert step.predicted_decrease() > 0, seed
        kept += gn.timings.get("uniform_rotation_kept_count", 0)
    assert kept >= 1             # the case arises here: the removed step went uphill


def test_block_diagonal_places_each_block_on_the_diagonal():
    from plastic_deform.solver.gauss_newton import _block_diagonal

    blocks = np.random.default_rng(5).standard_normal((4, 3, 3))
    dense = _block_diagonal(blocks).toarray()
    for i, b in enumerate(blocks):
        np.testing.assert_array_equal(dense[3 * i:3 * i + 3, 3 * i:3 * i + 3], b)
    assert np.count_nonzero(dense) == blocks.size


def _trial_setup():
    """A small held grid pulled up, at its first state: (gn, pb, p, state, Φ, a good step, its
    predicted decrease)."""
    X, F = grid(6, bump=0.3, jitter=0.2)
    lm, fixed = np.array([20, 24]), [0, 1, 2, 3, 4]
    setup = prepare(X, F, lm, X[lm] + [0.0, 0.0, 0.4], fixed, Settings(alpha=1e-3, beta=1e-3))
    gn, pb = setup.gn, setup.problem
    p = identity_plasticity(len(F)).ravel()
    eq = gn.equilibrium(p, pb.X)
    state = State(p, eq, gn.initial_motions(eq.x))
    res = gn.residual(p, eq.x, state.motions)
    phi = gn.objective(res)
    step = gn.step(state, res, 1e-4, lambda: False).scaled(0.5)
    return gn, pb, p, state, phi, step, step.predicted_decrease()


def test_a_trial_that_will_not_decrease_phi_is_given_up_before_it_converges():
    """A trial equilibrium is stopped once Newton is close to x̃ and Φ there is no lower than at
    the current state; a trial that decreases Φ runs to convergence."""
    gn, pb, p, state, phi, step, pred = _trial_setup()
    x_pred = pb.dofs.add(state.x, step.dy)

    def trial(q, x_start, give_up):
        before = gn.timings.get("newton_count", 0)
        out = gn.equilibrium(q, x_start, give_up=give_up)
        return out, gn.timings["newton_count"] - before

    good, _ = trial(p + step.zp, x_pred, gn._hopeless(p + step.zp, state.motions, phi, pred))
    assert good is not None and phi - gn.objective(gn.residual(p + step.zp, good.x, state.motions)) > 0
    bad = p - step.zp                                       # uphill: Φ grows
    full, n_full = trial(bad, pb.dofs.add(state.x, -step.dy), None)
    assert full is not None and gn.objective(gn.residual(bad, full.x, state.motions)) > phi
    given_up, n = trial(bad, pb.dofs.add(state.x, -step.dy), gn._hopeless(bad, state.motions, phi, pred))
    assert given_up is None and n < n_full and gn.timings["given_up_count"] == 1


#: Relative Newton decrements of a trial equilibrium logged on the Fig. 17l ears: a soft mode.
PLATEAU = [5e-3, 6e-5, 3e-5, 2e-6, 9e-7, 6e-7, 4e-7, 4e-7, 3e-7, 3e-7, 3e-7]


def test_a_trial_equilibrium_that_creeps_is_given_up_and_one_that_speeds_up_is_not():
    """Decrement sequences of trial equilibria logged on the Fig. 17l ears and the beetle: near x̃
    a plateau (a soft mode) cannot reach the convergence test in the steps left; a slow start
    that turns quadratic, and quadratic convergence, are left to run."""
    from plastic_deform.solver.equilibrium import CONVERGED
    from plastic_deform.solver.gauss_newton import creeps

    def first_stop(decrements, max_iters=12):
        return next((k for k in range(1, len(decrements) + 1) if creeps(decrements[:k], max_iters)), None)

    assert first_stop(PLATEAU) == 7                 # two rates of 2/3 in a row, five steps early
    rising = [5e-4, 6e-6, 5e-6, 5e-6, 6e-6, 7e-6]   # moving away from x̃
    assert first_stop(rising) == 4
    speeds_up = [5e-3, 1e-3, 4e-4, 2e-4, 1e-4, 3e-5, 5e-6, 7e-8]
    assert first_stop(speeds_up) is None
    assert first_stop([5e-3, 2e-5, 3e-10]) is None
    far = [0.5, 0.4, 0.35, 0.3, 0.28]               # far from x̃ a stall may still snap through
    assert first_stop(far) is None
    # Slow but with enough steps left to get there at that rate: not hopeless.
    slow = [1e-9, 7e-10, 5e-10]
    assert 5e-10 * (5 / 7) ** 9 < CONVERGED and first_stop(slow) is None


def test_a_trial_whose_newton_creeps_is_given_up_by_its_give_up():
    # The trial's give_up sees each Newton decrement; on a good step (ρ > 0) only the creep stops it.
    gn, pb, p, state, phi, step, pred = _trial_setup()
    give_up = gn._hopeless(p + step.zp, state.motions, phi, pred)
    x_pred = pb.dofs.add(state.x, step.dy)
    stopped_at = next(k for k, d in enumerate(PLATEAU, 1) if give_up(x_pred, d))
    assert stopped_at == 7 and gn.timings["creeping_count"] == 1


def test_a_stage_before_a_lower_bias_ends_when_the_landmarks_stop_approaching():
    """β is lowered only to reach the landmarks: a stage whose next one lowers it moves on once
    the farthest landmark comes less than ``continuation`` closer, though Φ still decreases.
    Other stages, and a solve whose landmarks are reached, wait for Φ to stall."""
    from dataclasses import replace

    from plastic_deform.solver.continuation import relaxed
    from plastic_deform.solver.gauss_newton import Iteration

    X, F = grid(5, bump=0.3)
    s = Settings(mode="edit")
    gn = prepare(X, F, [12], [X[12] + [0, 0, 0.3]], fixed=list(range(5)), settings=s).gn
    covered = replace(gn.stage, alpha=s.resolved("alpha_min"), spread=1e6,
                      thickness=gn.stage.final_thickness)
    assert relaxed(covered, s, gn.where.covers).beta < covered.beta     # next: a lower β

    def history(before, after):
        return [Iteration(k, 1.0, d, d, 0.0, 0.0) for k, d in enumerate((before, after))]

    gn.stage = covered
    assert gn._approach_stalls(history(1.0, 0.995), reached=False)
    assert not gn._approach_stalls(history(1.0, 0.95), reached=False)
    assert not gn._approach_stalls(history(1.0, 1.0), reached=True)
    gn.stage = replace(covered, alpha=1e-6)                              # next: a lower α
    assert not gn._approach_stalls(history(1.0, 1.0), reached=False)
    gn.stage = replace(covered, thickness=4 * covered.final_thickness)  # next: a thinner shell
    assert not gn._approach_stalls(history(1.0, 1.0), reached=False)


def test_a_step_that_never_finds_a_decrease_stops_as_no_decrease_not_converged():
    """When every trial fails, the trust region shrinks the step to nothing; that is the end of
    the decrease, not a stationary point, and the solve must say so."""
    from plastic_deform.solver.gauss_newton import Stop
    from plastic_deform.solver.step_control import TrustRegion

    gn, pb, p, state, phi, step, pred = _trial_setup()
    res = gn.residual(p, state.x, state.motions)
    gn.equilibrium = lambda *args, **kwargs: None             # no trial equilibrium converges
    trust = TrustRegion(gn.settings.damping, gn.settings.max_displacement, gn.settings.max_displacement)
    stop, _ = gn._trial(state, res, phi, trust, False, lambda: False)
    assert stop is Stop.NO_DECREASE


def test_a_stage_with_a_lowered_bias_ends_once_the_landmarks_are_reached(monkeypatch):
    """β is lowered only to reach the landmarks: in a stage with a lowered β the solve stops at
    the first iteration that reaches them. Iterating on there buys accuracy below the tolerance
    with plastic change the lowered bias hardly prices."""
    from plastic_deform.solver import solve
    from plastic_deform.solver.gauss_newton import GaussNewton

    X, F = grid(9, bump=0.3)
    s = Settings(mode="edit", beta=10.0)     # too stiff a start for the pull: β must come down
    diag = np.linalg.norm(np.ptp(X, axis=0))

    def run():
        r = solve(X, F, [40], [X[40] + [0, 0, 0.8]], fixed=list(range(9)), settings=s)
        errors = [100 * it.landmark_max / diag for it in r.iterations]
        return r, errors, np.abs(r.plastic.s - identity_plasticity(len(F))[:, :3]).sum()

    stopped, errors, change = run()
    assert stopped.stop_reason == "landmarks reached" and stopped.plastic.beta < s.beta
    assert errors[-1] <= s.landmark_tolerance < errors[-2]
    monkeypatch.setattr(GaussNewton, "_bias_lowered", lambda self: False)
    on, errors_on, change_on = run()
    assert len(errors_on) > len(errors) and errors_on[:len(errors)] == errors
    assert change_on > change
