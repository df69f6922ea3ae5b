"""What differs between solver paths: sparse factor/solve and topology.

A backend has ``name``, ``factor(K) -> Factor`` (``Factor.solve(b)`` for (n,) or (n, k) right-hand
sides) and ``topology(triangles, n_vertices) -> Topology``, plus ``face_normals(x, faces)`` and
``double_areas(x, faces)``. Everything else is shared numpy code. The libigl path is
:mod:`.igl_backend`; :func:`get_backend` picks one by name.
"""

import hashlib
import os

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
    sides are ordered first (recursively), the separating level last. On shell stiffness
    matrices this beats SuperLU's own minimum-degree orderings: at 20k triangles the
    factorization takes 1.8 s instead of 4.7-5.2 s, with 18% less fill."""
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


class _Orderings:
    """The last few nested-dissection orderings by sparsity pattern: every Newton step factors
    a matrix of the same pattern."""

    def __init__(self, size=4):
        self._kept, self._size = {}, size

    def get(self, K):
        key = hashlib.blake2b(K.indptr.tobytes() + K.indices.tobytes(), digest_size=16).digest()
        if key not in self._kept:
            if len(self._kept) >= self._size:
                self._kept.pop(next(iter(self._kept)))
            self._kept[key] = nested_dissection(K)
        return self._kept[key]


_orderings = _Orderings()


class _SuperLUFactor:
    def __init__(self, K):
        K = sp.csc_matrix(K)
        K.sort_indices()
        self._perm = _orderings.get(K)
        try:
            # Symmetric mode: diagonal pivots in our symmetric ordering (Cholesky-like fill).
            self._lu = spla.splu(K[self._perm][:, self._perm].tocsc(), permc_spec="NATURAL",
                                 diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
        except RuntimeError as exc:
            raise SingularMatrix(str(exc)) from None

    def solve(self, b):
        b = np.asarray(b, dtype=np.float64)
        x = np.empty_like(b)
        x[self._perm] = self._lu.solve(b[self._perm])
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
    - ``"auto"``: libigl topology, normals and metrics but **SciPy's SuperLU for the
      factorizations** (``IglBackend(factorization="scipy")``, name ``"igl+superlu"``) when
      libigl imports, else :class:`PythonBackend`.

    Evidence (``bench/results/backends.json``, ``python bench/backends.py``, 2-core machine,
    libigl 2.6.3, nine cases): libigl's ``min_quad_with_fixed_precompute`` holds the GIL for
    its whole duration -- 0.3 s on tube (3.5k triangles), 0.5-1.6 s on bunny_grow, cactus,
    cylinder and bar (7-12k), 2.2 s on a 17k-triangle tube, far over the 100 ms a Blender UI
    frame may lose inside the iteration loop -- and Eigen's simplicial Cholesky is at best
    comparable to SuperLU (supernodal, releases the GIL): time inside factor() igl/python
    0.79-1.76x, median 0.97x; igl's solves are slower. So every factorization stays SuperLU.
    The libigl topology (same arrays, checked attribute by attribute) is built once per solve
    outside the loop: 0.08 s (longest single call 0.03 s) vs 0.015-0.03 s for numpy at
    17k triangles, so ``auto`` costs what ``"python"`` costs (within noise) and its
    deformation is bit-identical to it; the max vertex difference of ``"igl"`` to ``"python"``
    is 1.1e-7 of the bounding-box diagonal (all nine cases below 1e-6). (Choosing plain python for ``auto``
    instead would be this function's ``return PythonBackend()``; nothing else depends on it.)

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

        return IglBackend(factorization="scipy")
    if name == "python":
        return PythonBackend()
    if name == "igl":
        reason = igl_import_error()
        if reason is not None:
            raise ValueError(f"backend 'igl' is not available: {reason}; use backend='python'")
        from .igl_backend import IglBackend

        return IglBackend(factorization="igl")
    raise ValueError(f"unknown backend {name!r}; expected 'auto', 'python' or 'igl'")
