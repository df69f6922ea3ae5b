"""What differs between solver paths: sparse factor/solve and topology.

A backend has ``name``, ``factor(K) -> Factor`` (``Factor.solve(b)`` for (n,) or (n, k) right-hand
sides) and ``topology(triangles, n_vertices) -> Topology``. Everything else is shared numpy code.
"""

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .mesh import Topology


class SingularMatrix(ArithmeticError):
    """The matrix could not be factored (singular or numerically so)."""


class _SuperLUFactor:
    def __init__(self, K):
        try:
            # Symmetric mode: diagonal pivots on a symmetric ordering (Cholesky-like fill).
            self._lu = spla.splu(sp.csc_matrix(K), permc_spec="MMD_AT_PLUS_A",
                                 diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
        except RuntimeError as exc:
            raise SingularMatrix(str(exc)) from None
        d = self._lu.U.diagonal()
        if not np.all(np.isfinite(d)) or np.min(np.abs(d)) <= 1e-14 * np.max(np.abs(d)):
            raise SingularMatrix("matrix is numerically singular")

    def solve(self, b):
        return self._lu.solve(np.asarray(b, dtype=np.float64))


class PythonBackend:
    """numpy + scipy only: SuperLU in symmetric mode, numpy topology."""

    name = "python"

    def factor(self, K):
        return _SuperLUFactor(K)

    def topology(self, triangles, n_vertices):
        return Topology(triangles, n_vertices)


def get_backend(name="auto"):
    """Backend by name: "python", "igl" or "auto" (igl when it imports, else python)."""
    if name in ("python", "auto"):
        return PythonBackend()
    if name == "igl":
        raise ValueError("the libigl backend is not available yet; use backend='python'")
    raise ValueError(f"unknown backend {name!r}; expected 'auto', 'python' or 'igl'")
