"""The outer problem: ∇Φ through the implicit-function Jacobian against finite differences of Φ
(with tight equilibrium solves), and the split regularizer factorization."""

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from plastic_deform.solver import Settings
from plastic_deform.solver.api import prepare
from plastic_deform.solver.backend import PythonBackend
from plastic_deform.solver.gauss_newton import State, _SplitFactor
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
    P = (setup.gn.A + 1e-3 * setup.gn.M).tocsr()
    b = np.random.default_rng(0).standard_normal(P.shape[0])
    x = _SplitFactor(PythonBackend(), P).solve(b)
    np.testing.assert_allclose(x, spla.spsolve(P.tocsc(), b), rtol=1e-6, atol=1e-6 * np.abs(x).max())
