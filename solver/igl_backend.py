"""The compiled path: libigl (PyPI ``libigl``, nanobind bindings of the C++ library) behind the
backend interface of :mod:`.backend`.

What libigl does here (everything else stays the shared numpy code of the solver):

- **Topology** (:meth:`IglBackend.topology`): ``triangle_triangle_adjacency`` (neighbors and
  their slots), ``edge_flaps`` (unique edges and the edge of every half-edge),
  ``facet_components`` (components through shared edges), ``split_nonmanifold`` (fans per
  vertex: each fan of triangles around a vertex becomes its own vertex) and ``is_edge_manifold``.
  The result is a :class:`~.mesh.Topology` with exactly the arrays of the numpy constructor.
  Input the numpy constructor rejects (bad indices, repeated vertices, non-manifold edges,
  inconsistent orientation) is handed to it, so the :class:`~.errors.MeshError` messages are
  the shared ones.
- **Sparse symmetric factor/solve** (:meth:`IglBackend.factor` with ``factorization="igl"``):
  ``min_quad_with_fixed_precompute`` (Eigen ``SimplicialLLT`` with ``pd=True``; when that
  fails -- indefinite K -- ``pd=False``, which libigl answers with Eigen's ``SparseLU``) into a
  ``min_quad_with_fixed_data`` object, then ``min_quad_with_fixed_solve`` for any number of
  right-hand sides: **the binding does reuse a precomputed factorization.** When neither
  factorization works (singular) or an LU solve is inaccurate, the matrix goes to
  SciPy's SuperLU (counted in ``stats["superlu_fallback"]``); a matrix SuperLU cannot factor
  raises :class:`~.factorization.SingularMatrix` as on the python path.
- **Face normals and areas** (``per_face_normals``, ``doublearea``), **rigid alignment**
  (``procrustes``) and the **benchmark metrics**: cotangent Laplacian and mixed Voronoi areas
  (``cotmatrix``, ``massmatrix``) for the mean curvature, and the self-intersection count
  (``copyleft.cgal.remesh_self_intersections`` in detect-only mode; the batched
  ``tri_tri_intersection_test_3d`` binding only tests one pair per call).

GIL: every libigl call holds Python's GIL for its whole duration (verified: a Python thread
makes no progress during ``min_quad_with_fixed_precompute``). Each call is timed into
``IglBackend.stats["calls"]`` (count, total and longest seconds per function) so the longest
GIL hold of a solve can be read off; see :func:`.backend.get_backend` for what ``auto``
concludes from that.
"""

import time

import numpy as np
import scipy.sparse as sp

import igl  # ImportError here means the compiled path is absent; get_backend handles it.

from .factorization import CholmodFactor, SuperLUFactor
from .mesh import Topology

_EMPTY_I = np.zeros(0, dtype=np.int64)


def _version():
    try:
        from importlib.metadata import version

        return version("libigl")
    except Exception:  # pragma: no cover - metadata missing in an unusual install
        return getattr(igl, "__version__", "unknown")


LIBIGL_VERSION = _version()


class _Stats(dict):
    """Per-function call statistics of libigl calls plus event counters."""

    def __init__(self):
        super().__init__(calls={}, superlu_fallback=0, lu=0, llt=0)

    def call(self, name, fn, *args):
        t0 = time.perf_counter()
        try:
            return fn(*args)
        finally:
            dt = time.perf_counter() - t0
            c = self["calls"].setdefault(name, {"count": 0, "seconds": 0.0, "max_seconds": 0.0})
            c["count"] += 1
            c["seconds"] += dt
            c["max_seconds"] = max(c["max_seconds"], dt)

    def longest_call(self):
        """(name, seconds) of the longest single libigl call so far, or (None, 0.0)."""
        if not self["calls"]:
            return None, 0.0
        name = max(self["calls"], key=lambda k: self["calls"][k]["max_seconds"])
        return name, self["calls"][name]["max_seconds"]


class _IglFactor:
    """Eigen Cholesky (SimplicialLLT), else Eigen SparseLU, of a symmetric sparse K through
    min_quad_with_fixed (``pd=True`` / ``pd=False``).

    ``solve(b)`` solves K x = b for (n,) or (n, k) b with the stored factorization: the energy
    is ``0.5 x'Kx + x'B``, so the solution of K x = b is the minimizer with ``B = -b``.
    """

    def __init__(self, K, stats):
        self._stats = stats
        K = sp.csc_matrix(K, dtype=np.float64)
        self.n = K.shape[0]
        self._K = K
        self._no_eq = sp.csc_matrix((0, self.n))
        self._fallback = None
        self.kind = None
        for pd, kind in ((True, "llt"), (False, "lu")):
            data = igl.min_quad_with_fixed_data()
            try:
                stats.call("min_quad_with_fixed_precompute", igl.min_quad_with_fixed_precompute,
                           K, _EMPTY_I, self._no_eq, pd, data)
            except RuntimeError:
                continue
            self._data, self.kind = data, kind
            stats[kind] += 1
            break
        if self.kind is None:
            self._use_superlu()

    def _use_superlu(self):
        self._stats["superlu_fallback"] += 1
        self.kind = "superlu"
        self._fallback = SuperLUFactor(self._K)  # raises SingularMatrix like the python path

    def solve(self, b):
        b = np.asarray(b, dtype=np.float64)
        if self._fallback is not None:
            return self._fallback.solve(b)
        B = b.reshape(self.n, -1)
        k = B.shape[1]
        x = self._stats.call("min_quad_with_fixed_solve", igl.min_quad_with_fixed_solve,
                             self._data, -B, np.zeros((0, k)), np.zeros((0, k)))
        x = np.asarray(x).reshape(b.shape)
        # Eigen's LLT/LU report no tiny pivots through the binding, so a numerically singular K
        # shows only in the answer: check the residual (one matvec); if it is not small against
        # b, SuperLU decides (and raises SingularMatrix like the python path when it must).
        ok = np.all(np.isfinite(x))
        if ok:
            ok = np.abs(self._K @ x - b).max(initial=0.0) <= 1e-6 * np.abs(b).max(initial=0.0)
        if not ok:
            self._use_superlu()
            return self._fallback.solve(b)
        return x


class IglBackend:
    """libigl topology, normals, alignment and metrics; factorization by libigl or SciPy.

    ``factorization="igl"`` (backend ``"igl"``): Eigen LLT/LU via min_quad_with_fixed, SuperLU
    only as fallback. ``factorization="scipy"``: SuperLU in symmetric mode exactly as
    :class:`~.backend.PythonBackend` (it releases the GIL), everything else by libigl.
    ``factorization="cholmod"``: CHOLMOD's supernodal Cholesky (PyPI ``cvxopt``), SuperLU for
    matrices that are not positive definite.
    """

    NAMES = {"igl": "igl", "scipy": "igl+superlu", "cholmod": "igl+cholmod"}

    def __init__(self, factorization="igl"):
        if factorization not in self.NAMES:
            raise ValueError(f"factorization must be one of {', '.join(self.NAMES)}, got {factorization!r}")
        self.factorization = factorization
        self.name = self.NAMES[factorization]
        self.version = LIBIGL_VERSION
        self.stats = _Stats()

    def __repr__(self):
        return f"IglBackend(factorization={self.factorization!r}, libigl {self.version})"

    # -- linear algebra ----------------------------------------------------------------------

    def factor(self, K):
        if self.factorization == "scipy":
            return SuperLUFactor(K)
        if self.factorization == "cholmod":
            return CholmodFactor(K)
        return _IglFactor(K, self.stats)

    # -- topology ----------------------------------------------------------------------------

    def topology(self, triangles, n_vertices):
        faces = np.asarray(triangles)
        try:
            n = int(n_vertices)
        except (TypeError, ValueError):
            return Topology(triangles, n_vertices)
        # Anything unusual goes to the numpy constructor: it raises the shared MeshError (or
        # handles the trivial empty mesh).
        if (faces.ndim != 2 or faces.shape[1:] != (3,) or len(faces) == 0 or n <= 0
                or faces.dtype.kind not in "iu"):
            return Topology(triangles, n_vertices)
        F = np.ascontiguousarray(faces, dtype=np.int64)
        if (F.min() < 0 or F.max() >= n
                or np.any((F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0]))):
            return Topology(triangles, n_vertices)
        call = self.stats.call
        manifold = call("is_edge_manifold", igl.is_edge_manifold, F)[0]
        if not manifold:
            return Topology(triangles, n_vertices)
        m = len(F)
        TT, TTi = call("triangle_triangle_adjacency", igl.triangle_triangle_adjacency, F)
        # libigl's edge j of a triangle is (F[j], F[j+1]), i.e. our edge (j + 2) % 3.
        perm = [1, 2, 0]
        nb = np.ascontiguousarray(TT[:, perm], dtype=np.int64)
        has = nb >= 0
        slot = np.where(has, (np.asarray(TTi, dtype=np.int64)[:, perm] + 2) % 3, -1)
        src, dst = F[:, [1, 2, 0]], F[:, [2, 0, 1]]
        rows = np.where(has, nb, 0)
        cols = np.where(has, slot, 0)
        # Consistent orientation: the neighbor runs the shared edge the other way.
        if np.any(has & (F[rows, (cols + 1) % 3] != dst)):
            return Topology(triangles, n_vertices)  # raises the orientation error
        opp = np.where(has, F[rows, cols], -1)

        uE, EMAP, _, _ = call("edge_flaps", igl.edge_flaps, F)
        uE = np.sort(np.asarray(uE, dtype=np.int64), axis=1)
        order = np.lexsort((uE[:, 1], uE[:, 0]))
        rank = np.empty(len(order), dtype=np.int64)
        rank[order] = np.arange(len(order))
        # EMAP[c * m + t] is the edge opposite corner c of triangle t (our edge c).
        face_edges = np.ascontiguousarray(rank[np.asarray(EMAP, dtype=np.int64).reshape(3, m).T])

        n_comp, C = call("facet_components", igl.facet_components, F)
        C = np.asarray(C, dtype=np.int64)
        _, first = np.unique(C, return_index=True)
        relabel = np.empty(len(first), dtype=np.int64)
        relabel[np.argsort(first)] = np.arange(len(first))
        face_component = relabel[C]

        SF, SVI = call("split_nonmanifold", igl.split_nonmanifold, F)
        used = np.unique(np.asarray(SF, dtype=np.int64))
        fans = np.bincount(np.asarray(SVI, dtype=np.int64)[used], minlength=n).astype(np.int64)

        topo = Topology.__new__(Topology)
        topo.faces = F
        topo.n_vertices = n
        topo.n_faces = m
        topo.neighbors = nb
        topo.opposite = opp
        topo.neighbor_slot = slot
        topo.edges = uE[order]
        topo.face_edges = face_edges
        bnd = ~has
        topo.boundary_edges = np.stack([src[bnd], dst[bnd]], axis=1).reshape(-1, 2)
        topo.boundary_vertices = np.unique(topo.boundary_edges)
        topo.face_component = face_component
        topo.n_components = int(n_comp)
        referenced = np.zeros(n, dtype=bool)
        referenced[F.reshape(-1)] = True
        topo.referenced = referenced
        vcomp = np.full(n, np.iinfo(np.int64).max, dtype=np.int64)
        np.minimum.at(vcomp, F.reshape(-1), np.repeat(face_component, 3))
        vcomp[~referenced] = -1
        topo.vertex_component = vcomp
        topo.fans_per_vertex = fans
        topo.nonmanifold_vertices = np.flatnonzero(fans > 1)
        return topo

    # -- geometry ----------------------------------------------------------------------------

    def face_normals(self, x, faces):
        """Area-weighted normals ``(x1 - x0) x (x2 - x0)`` (m, 3), as :func:`.forms.face_normals`."""
        V = np.ascontiguousarray(x, dtype=np.float64)
        F = np.ascontiguousarray(faces, dtype=np.int64)
        N = self.stats.call("per_face_normals", igl.per_face_normals, V, F, np.zeros(3))
        return N * self.double_areas(V, F)[:, None]

    def double_areas(self, x, faces):
        """Twice the triangle areas (m,)."""
        V = np.ascontiguousarray(x, dtype=np.float64)
        F = np.ascontiguousarray(faces, dtype=np.int64)
        return np.asarray(self.stats.call("doublearea", igl.doublearea, V, F)).reshape(-1)

    def rigid_fit(self, points, targets, weights=None):
        """Rotation Q and translation t minimizing ``sum_i w_i |Q p_i + t - q_i|²`` (no
        reflection), by ``procrustes`` on the weighted, centered points."""
        P = np.asarray(points, dtype=np.float64)
        T = np.asarray(targets, dtype=np.float64)
        w = np.ones(len(P)) if weights is None else np.asarray(weights, dtype=np.float64)
        w = w / w.sum()
        cp, ct = w @ P, w @ T
        sw = np.sqrt(w)[:, None]
        _, R, _ = self.stats.call("procrustes", igl.procrustes, sw * (P - cp), sw * (T - ct),
                                  False, False)
        Q = np.asarray(R).T  # procrustes works on row vectors: X R ≈ Y
        return Q, ct - Q @ cp

    # -- benchmark metrics -------------------------------------------------------------------

    def cotangent_laplacian_vectors(self, x, faces):
        """``(Lx)_i = sum_j (cot a_ij + cot b_ij)(x_j - x_i)`` (n, 3) = 2 · cotmatrix · x
        (libigl's cotmatrix carries the factor 1/2)."""
        V = np.ascontiguousarray(x, dtype=np.float64)
        F = np.ascontiguousarray(faces, dtype=np.int64)
        L = self.stats.call("cotmatrix", igl.cotmatrix, V, F)
        return 2.0 * (L @ V)

    def vertex_areas(self, x, faces, kind="voronoi"):
        """Mixed Voronoi (Meyer et al. 2003) or barycentric vertex areas (n,) by massmatrix."""
        V = np.ascontiguousarray(x, dtype=np.float64)
        F = np.ascontiguousarray(faces, dtype=np.int64)
        t = {"voronoi": igl.MASSMATRIX_TYPE_VORONOI,
             "barycentric": igl.MASSMATRIX_TYPE_BARYCENTRIC}[kind]
        M = self.stats.call("massmatrix", igl.massmatrix, V, F, t)
        return np.asarray(M.diagonal()).reshape(-1)

    def self_intersections(self, x, faces, return_pairs=False):
        """Intersecting pairs of triangles that share no vertex, each pair once (int, or
        ``(int, pairs (p, 2))``): exact CGAL predicates of libigl's
        ``copyleft.cgal.remesh_self_intersections`` in detect-only mode. Unlike the numpy count
        of the benchmarks, coplanar overlaps are counted too."""
        V = np.ascontiguousarray(x, dtype=np.float64)
        F = np.ascontiguousarray(faces, dtype=np.int64)
        pairs = np.zeros((0, 2), dtype=np.int64)
        if len(F) >= 2:
            from igl.copyleft import cgal

            out = self.stats.call("remesh_self_intersections", cgal.remesh_self_intersections,
                                  V, F, True, False, False, False, 2 ** 30)
            IF = np.asarray(out[2], dtype=np.int64).reshape(-1, 2)
            shared = (F[IF[:, 0]][:, :, None] == F[IF[:, 1]][:, None, :]).any(axis=(1, 2))
            pairs = np.sort(IF[~shared], axis=1)
            pairs = np.unique(pairs, axis=0) if len(pairs) else pairs.reshape(0, 2)
        return (len(pairs), pairs) if return_pairs else len(pairs)
