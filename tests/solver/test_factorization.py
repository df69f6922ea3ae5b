"""The factorizations every backend shares: SuperLU's and CHOLMOD's exact solves (each in its own
fill-reducing ordering), CHOLMOD's pattern reuse and its hand-over of indefinite matrices."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from plastic_deform.solver.backend import PythonBackend, cholmod_import_error


def grid_laplacian(n):
    """5-point Laplacian + identity on an n x n grid (SPD), natural row-major numbering."""
    T = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n))
    return (sp.kron(sp.identity(n), T) + sp.kron(T, sp.identity(n)) + sp.identity(n * n)).tocsc()


def test_superlu_factor_solves_exactly():
    K = grid_laplacian(30)
    rng = np.random.default_rng(0)
    b = rng.standard_normal((K.shape[0], 3))
    x = PythonBackend().factor(K).solve(b)
    np.testing.assert_allclose(K @ x, b, atol=1e-10)


# -- CHOLMOD (auto's factorization when cvxopt imports) ---------------------------------------

needs_cholmod = pytest.mark.skipif(cholmod_import_error() is not None,
                                   reason=str(cholmod_import_error()))


@needs_cholmod
def test_cholmod_solves_like_superlu_and_reuses_the_pattern():
    from plastic_deform.solver.factorization import CholmodFactor, pattern_piece

    K = grid_laplacian(30).tocsr()
    b = np.random.default_rng(1).standard_normal((K.shape[0], 2))
    f = CholmodFactor(K)
    assert f._superlu is None  # SPD: CHOLMOD did it
    np.testing.assert_allclose(f.solve(b), PythonBackend().factor(K).solve(b), atol=1e-10)
    np.testing.assert_allclose(f.solve(b[:, 0]), f.solve(b)[:, 0], atol=1e-14)
    again = CholmodFactor(2.0 * K)  # same pattern, other values: same template, new factor
    assert (pattern_piece("cholmod_pattern", K.tocsc(), None)
            is pattern_piece("cholmod_pattern", (2.0 * K).tocsc(), None))
    np.testing.assert_allclose(again.solve(b), 0.5 * f.solve(b), atol=1e-10)
    np.testing.assert_allclose(f.solve(b), PythonBackend().factor(K).solve(b), atol=1e-10)  # kept


@needs_cholmod
def test_cholmod_hands_indefinite_matrices_to_superlu():
    from plastic_deform.solver.factorization import CholmodFactor

    K = (grid_laplacian(20) - 3.37 * sp.identity(400)).tocsr()  # eigenvalues on both sides of 0
    f = CholmodFactor(K)
    assert f._superlu is not None
    b = np.ones(400)
    np.testing.assert_allclose(K @ f.solve(b), b, atol=1e-9)


@needs_cholmod
def test_cholmod_refactors_a_dropped_factor_in_place_and_never_a_live_one():
    import gc

    from plastic_deform.solver.factorization import CholmodFactor, pattern_piece

    K = grid_laplacian(25).tocsr()
    b = np.random.default_rng(2).standard_normal(K.shape[0])
    kept = CholmodFactor(K)
    dropped = CholmodFactor(3.0 * K)
    pattern = pattern_piece("cholmod_pattern", K.tocsc(), lambda K: None)
    spare = dropped._chol
    del dropped
    gc.collect()
    assert any(c is spare for c in pattern.spare)
    reused = CholmodFactor(5.0 * K)
    assert reused._chol is spare  # refactored in place: no symbolic analysis
    np.testing.assert_allclose(reused.solve(b), spla.spsolve(5.0 * K.tocsc(), b), atol=1e-10)
    np.testing.assert_allclose(kept.solve(b), spla.spsolve(K.tocsc(), b), atol=1e-10)  # untouched
