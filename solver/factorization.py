"""Sparse symmetric factorizations shared by every backend: SciPy's SuperLU and CHOLMOD (through
cvxopt), each in its own fill-reducing ordering; ``Factor.solve(b)`` for (n,) or (n, k)
right-hand sides.

What a factorization needs from a sparsity pattern alone (CHOLMOD's template and a spare
factor) is kept in :data:`PATTERNS`, a process-wide :class:`~.reuse.Reuse`: every Newton step
factors a matrix of the same pattern.
"""

import threading
import weakref

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .reuse import Reuse, fingerprint

#: Pattern-only pieces of factorizations, for the whole process (solves may run in two threads).
PATTERNS = Reuse()


class SingularMatrix(ArithmeticError):
    """The matrix could not be factored (singular or numerically so)."""


def pattern_piece(name, K, build):
    """``build(K)`` kept in :data:`PATTERNS` under K's sparsity pattern (CSR/CSC arrays)."""
    return PATTERNS.get(name, fingerprint(K.shape, K.indptr, K.indices), lambda: build(K))


class SuperLUFactor:
    def __init__(self, K):
        K = sp.csc_matrix(K)
        try:
            # Symmetric mode: diagonal pivots in SuperLU's minimum-degree ordering of K + Kᵀ.
            self._lu = spla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                 options=dict(SymmetricMode=True))
        except RuntimeError as exc:
            raise SingularMatrix(str(exc)) from None

    def solve(self, b):
        x = self._lu.solve(np.asarray(b, dtype=np.float64))
        if not np.all(np.isfinite(x)):
            raise SingularMatrix("matrix is numerically singular")
        return x


def cholmod_import_error():
    """None when CHOLMOD imports (SuiteSparse, bundled in PyPI ``cvxopt``), else the reason."""
    try:
        import cvxopt.cholmod  # noqa: F401
    except Exception as exc:  # ImportError, or a broken binary wheel
        return f"cvxopt is not importable ({type(exc).__name__}: {exc}); pip install cvxopt"
    return None


class _CholmodPattern:
    """What a CHOLMOD factorization needs from the pattern of a symmetric CSC matrix: the
    entries of its lower triangle and a cvxopt matrix of that pattern whose values are replaced
    per factorization. ``spare`` holds factors of this pattern that no :class:`CholmodFactor`
    uses any more: CHOLMOD refactors one in place, which skips the symbolic analysis (its
    ordering, a third of a factorization's time on shells)."""

    SPARES = 1  # the one dropped before the next factorization: memory for one factor more

    def __init__(self, K):
        from cvxopt import matrix, spmatrix

        n = K.shape[0]
        cols = np.repeat(np.arange(n), np.diff(K.indptr))
        self.lower = K.indices >= cols

        def ints(a):  # cvxopt's 'i' is a C long ("l"): 32 bits on Windows
            return matrix(np.ascontiguousarray(a, dtype="l"), tc="i")

        self.matrix = spmatrix(matrix(np.ascontiguousarray(K.data[self.lower], dtype=np.float64)),
                               ints(K.indices[self.lower]), ints(cols[self.lower]), (n, n))
        self.lock = threading.Lock()  # self.matrix holds one matrix's values at a time
        self.spare = []

    def release(self, chol):
        if len(self.spare) < self.SPARES:
            self.spare.append(chol)  # list.append is atomic: safe from a finalizer in any thread


class CholmodFactor:
    """Supernodal Cholesky of a symmetric K by CHOLMOD (through cvxopt) in CHOLMOD's own ordering
    (AMD on every shell measured: a nested dissection by BFS levels had 1.1-4.4x its fill). K that
    is not positive definite is factored by SuperLU instead, the LU the python path uses, so
    Newton sees the same directions on every path."""

    def __init__(self, K):
        from cvxopt import cholmod, matrix

        if sp.isspmatrix_csr(K):  # symmetric: its CSR arrays are the CSC arrays of K (no copy)
            K = sp.csc_matrix((K.data, K.indices, K.indptr), shape=K.shape)
        K = sp.csc_matrix(K)
        if not K.has_sorted_indices:
            K = K.sorted_indices()
        pattern = pattern_piece("cholmod_pattern", K, _CholmodPattern)
        self._superlu = None
        try:
            chol = pattern.spare.pop()
        except IndexError:
            chol = None
        with pattern.lock:
            pattern.matrix.V = matrix(K.data[pattern.lower])
            if chol is None:
                chol = cholmod.symbolic(pattern.matrix)
            try:
                cholmod.numeric(pattern.matrix, chol)
            except ArithmeticError:
                chol = None                  # a failed factor is not refactored again
        self._chol = chol
        if chol is None:
            self._superlu = SuperLUFactor(K)
        else:
            weakref.finalize(self, pattern.release, chol)

    def solve(self, b):
        if self._superlu is not None:
            return self._superlu.solve(b)
        from cvxopt import cholmod, matrix

        b = np.asarray(b, dtype=np.float64)
        x = matrix(np.asfortranarray(b.reshape(len(b), -1)))
        cholmod.solve(self._chol, x)
        x = np.array(x).reshape(b.shape)
        if not np.all(np.isfinite(x)):
            raise SingularMatrix("matrix is numerically singular")
        return x
