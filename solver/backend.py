"""What differs between solver paths: sparse factor/solve and topology.

A backend has ``name``, ``factor(K) -> Factor`` (``Factor.solve(b)`` for (n,) or (n, k) right-hand
sides) and ``topology(triangles, n_vertices) -> Topology``, plus ``face_normals(x, faces)`` and
``double_areas(x, faces)``. Everything else is shared numpy code. The libigl path is
:mod:`.igl_backend`; :func:`get_backend` picks one by name.
"""

import hashlib
import os
import threading

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse import csgraph

from .forms import face_normals as _face_normals
from .mesh import Topology

#: Environment variable that decides what ``"auto"`` means (``python``, ``igl`` or ``auto``);
#: the test suite runs on the igl path with ``PLASTIC_DEFORM_BACKEND=igl``.
BACKEND_ENV = "PLASTIC_DEFORM_BACKEND"


class SingularMatrix(ArithmeticError):
    """The matrix could not be factored (singular or numerically so)."""


def nested_dissection(pattern, leaf=64):
    """Fill-reducing symmetric ordering (n,) of a sparse matrix's graph by nested dissection.

    Each level splits the graph at the middle BFS level from a pseudo-peripheral node: the two
    sides are ordered first (recursively), the separating level last. CHOLMOD factors shell
    stiffness matrices in it as fast as in its own AMD ordering or faster (0.39 s instead of
    0.56 s at 20k triangles); SuperLU does not do well in it (see ``_SuperLUFactor``)."""
    G = sp.csr_matrix(pattern, dtype=bool)
    G = (G + G.T).tocsr()
    out = []

    def split(nodes):
        if len(nodes) <= leaf:
            out.append(nodes)
            return
        sub = G[nodes][:, nodes]
        d = csgraph.dijkstra(sub, indices=0, unweighted=True)
        far = int(np.argmax(np.where(np.isfinite(d), d, -1.0)))
        d = csgraph.dijkstra(sub, indices=far, unweighted=True)
        d[~np.isfinite(d)] = d[np.isfinite(d)].max() + 1  # other components: one side
        levels = np.bincount(d.astype(np.int64))
        if len(levels) < 3:  # too dense to split
            out.append(nodes)
            return
        mid = min(max(int(np.searchsorted(np.cumsum(levels), len(nodes) / 2)), 1), len(levels) - 2)
        split(nodes[d < mid])
        split(nodes[d > mid])
        out.append(nodes[d == mid])

    split(np.arange(G.shape[0]))
    return np.concatenate(out)


class _PerPattern:
    """``build(K)`` for the last few sparsity patterns: every Newton step factors a matrix of
    the same pattern, so what depends on the pattern alone is built once."""

    def __init__(self, build, size=4):
        self._build, self._kept, self._size = build, {}, size
        self._lock = threading.Lock()  # solves on two objects may run in two threads

    def get(self, K):
        key = hashlib.blake2b(K.indptr.tobytes() + K.indices.tobytes(), digest_size=16).digest()
        with self._lock:
            if key not in self._kept:
                if len(self._kept) >= self._size:
                    self._kept.pop(next(iter(self._kept)))
                self._kept[key] = self._build(K)
            return self._kept[key]


_orderings = _PerPattern(nested_dissection)


class _SuperLUFactor:
    def __init__(self, K):
        K = sp.csc_matrix(K)
        try:
            # Symmetric mode: diagonal pivots in SuperLU's minimum-degree ordering of K + Kᵀ.
            # Our nested dissection has less fill on spheres (2.5 s instead of 4.2 s at 20k
            # triangles), but SuperLU is up to 50x slower in it on bars and flat sheets (11 s
            # instead of 0.7 s on the twist bar, 7.6 s instead of 0.15 s on the gingerman).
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
    entries of its lower triangle, a cvxopt matrix of that pattern whose values are replaced
    per factorization, and the nested-dissection ordering (CHOLMOD's own AMD is up to 1.4x
    slower on shell stiffness matrices: 0.56 s instead of 0.39 s on a 20k-triangle sphere)."""

    def __init__(self, K):
        from cvxopt import matrix, spmatrix

        n = K.shape[0]
        cols = np.repeat(np.arange(n), np.diff(K.indptr))
        self.lower = K.indices >= cols

        def ints(a):  # cvxopt's 'i' is a C long: 32 bits on Windows
            return matrix(a.tolist(), tc="i")

        self.matrix = spmatrix(K.data[self.lower].tolist(), ints(K.indices[self.lower]),
                               ints(cols[self.lower]), (n, n))
        self.perm = ints(_orderings.get(K))
        self.lock = threading.Lock()  # self.matrix holds one matrix's values at a time


_cholmod_patterns = _PerPattern(_CholmodPattern)


class _CholmodFactor:
    """Supernodal Cholesky of a symmetric K by CHOLMOD (through cvxopt) in our ordering. K that
    is not positive definite is factored by SuperLU instead, the LU the python path uses, so
    Newton sees the same directions on every path."""

    def __init__(self, K):
        from cvxopt import cholmod, matrix

        if sp.isspmatrix_csr(K):  # symmetric: its CSR arrays are the CSC arrays of K (no copy)
            K = sp.csc_matrix((K.data, K.indices, K.indptr), shape=K.shape)
        K = sp.csc_matrix(K)
        if not K.has_sorted_indices:
            K = K.sorted_indices()
        pattern = _cholmod_patterns.get(K)
        self._superlu = None
        with pattern.lock:
            pattern.matrix.V = matrix(K.data[pattern.lower])
            self._chol = cholmod.symbolic(pattern.matrix, p=pattern.perm)
            try:
                cholmod.numeric(pattern.matrix, self._chol)
            except ArithmeticError:
                self._chol = None
        if self._chol is None:
            self._superlu = _SuperLUFactor(K)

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


class PythonBackend:
    """numpy + scipy only: SuperLU in symmetric mode, numpy topology."""

    name = "python"

    def factor(self, K):
        return _SuperLUFactor(K)

    def topology(self, triangles, n_vertices):
        return Topology(triangles, n_vertices)

    def face_normals(self, x, faces):
        """Area-weighted normals (m, 3), :func:`.forms.face_normals`."""
        return _face_normals(x, faces)

    def double_areas(self, x, faces):
        return np.linalg.norm(_face_normals(x, faces), axis=1)


def igl_import_error():
    """None when libigl imports, else the reason (a string) it does not."""
    try:
        import igl  # noqa: F401
    except Exception as exc:  # ImportError, or a broken binary wheel (OSError, ...)
        return f"libigl is not importable ({type(exc).__name__}: {exc}); pip install libigl"
    return None


def get_backend(name="auto"):
    """Backend by name: ``"python"``, ``"igl"`` or ``"auto"``.

    - ``"python"``: :class:`PythonBackend` (numpy topology, SciPy SuperLU).
    - ``"igl"``: :class:`~.igl_backend.IglBackend` with libigl everywhere, including the
      factorizations (Eigen SimplicialLLT, SparseLU for indefinite K, via
      ``min_quad_with_fixed``); ``ValueError`` (with the reason) when libigl does not import.
    - ``"auto"``: libigl topology, normals and metrics with the fastest factorization at hand:
      CHOLMOD (``"igl+cholmod"``) when cvxopt imports, else SuperLU (``"igl+superlu"``);
      :class:`PythonBackend` when libigl does not import.

    Evidence (``bench/results/backends.md``, ``python bench/backends.py``, 2-core machine):
    libigl's ``min_quad_with_fixed_precompute`` holds the GIL for its whole duration (2.2 s at
    17k triangles) and Eigen's simplicial Cholesky is at best comparable to SuperLU, so libigl
    does no factorization in ``auto``. CHOLMOD's supernodal Cholesky in our nested-dissection
    ordering factors the shell stiffness several times faster than SuperLU (0.4 s vs 4.2 s at
    20k triangles, sphere); it holds the GIL too, which is why the add-on solves in a child process.
    Indefinite K goes to SuperLU on every path. libigl topology is built once per solve,
    outside the loop.

    ``$PLASTIC_DEFORM_BACKEND`` (``python``/``igl``/``auto``) overrides what ``"auto"``
    resolves to (the test suite uses it); explicit names are never overridden.
    """
    if name == "auto":
        env = os.environ.get(BACKEND_ENV, "").strip().lower()
        if env and env != "auto":
            if env not in ("python", "igl"):
                raise ValueError(f"${BACKEND_ENV}={env!r}; expected 'auto', 'python' or 'igl'")
            return get_backend(env)
        if igl_import_error() is not None:
            return PythonBackend()
        from .igl_backend import IglBackend

        return IglBackend(factorization="scipy" if cholmod_import_error() else "cholmod")
    if name == "python":
        return PythonBackend()
    if name == "igl":
        reason = igl_import_error()
        if reason is not None:
            raise ValueError(f"backend 'igl' is not available: {reason}; use backend='python'")
        from .igl_backend import IglBackend

        return IglBackend(factorization="igl")
    raise ValueError(f"unknown backend {name!r}; expected 'auto', 'python' or 'igl'")
