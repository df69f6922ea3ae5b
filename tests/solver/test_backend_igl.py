"""solver/igl_backend.py: the libigl path gives the same Topology, factors and geometry as the
numpy path (skipped, with the reason, only where libigl does not import)."""

import threading
import time

import numpy as np
import pytest
import scipy.sparse as sp

from plastic_deform.solver.backend import (BACKEND_ENV, PythonBackend, SingularMatrix,
                                           cholmod_import_error, get_backend, igl_import_error)
from plastic_deform.solver.errors import MeshError
from plastic_deform.solver.mesh import Topology, read_mesh, triangulate

from repo_paths import MESHES
from solver_meshes import flat_grid

REASON = igl_import_error()
pytestmark = pytest.mark.skipif(REASON is not None, reason=str(REASON))

ATTRS = ("faces", "n_vertices", "n_faces", "neighbors", "opposite", "neighbor_slot", "edges",
         "face_edges", "boundary_edges", "boundary_vertices", "face_component", "n_components",
         "vertex_component", "referenced", "nonmanifold_vertices", "fans_per_vertex")


def assert_same_topology(a, b):
    assert set(vars(a)) == set(vars(b)), set(vars(a)) ^ set(vars(b))
    for name in vars(a):
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray) and x.dtype == y.dtype, name
            assert x.shape == y.shape and np.array_equal(x, y), name
        else:
            assert x == y and type(x) is type(y), name
    assert a.n_edges == b.n_edges and repr(a) == repr(b)


def igl_backend():
    from plastic_deform.solver.igl_backend import IglBackend

    return IglBackend()


# ---------------------------------------------------------------------------------------------
# meshes


def generated():
    from bench.cases import grid_plate, icosphere, open_tube

    V, F = icosphere(3)
    yield "icosphere3", V, F
    V, F = grid_plate(9)
    yield "plate9", V, F
    V, F = open_tube(rings=7, segments=10)
    yield "tube", V, F
    V, F = flat_grid(4, 3)
    yield "grid", V, F
    # two components, shuffled triangle order, unreferenced vertices in between
    V1, F1 = icosphere(1)
    V2, F2 = flat_grid(3, 3)
    V = np.concatenate([V1, np.zeros((2, 3)), V2 + 5])
    F = np.concatenate([F1, F2 + len(V1) + 2])
    F = F[np.random.default_rng(1).permutation(len(F))]
    yield "two_components_unreferenced", V, F
    # bowtie: two fans meeting at vertex 0, and a vertex shared by three fans
    V = np.random.default_rng(2).random((10, 3))
    F = np.array([[0, 1, 2], [0, 2, 3], [0, 4, 5], [0, 5, 6], [0, 7, 8], [9, 1, 0]])
    yield "bowties", V, F
    yield "single", np.eye(3), np.array([[0, 1, 2]])
    # two triangles on the same three vertices, opposite orientation (closed "pillow")
    yield "pillow", np.eye(3), np.array([[0, 1, 2], [0, 2, 1]])
    tet = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    yield "tetrahedron", np.random.default_rng(3).random((4, 3)), tet
    # large vertex indices in a wide int type, uint32 faces
    V, F = flat_grid(3, 2)
    yield "uint32", V, F.astype(np.uint32)


def _repo_mesh_paths():
    paths = sorted(p for p in MESHES.rglob("*") if p.suffix.lower() in (".off", ".obj"))
    # armadillo (4 MB OBJ) is read in ~2 s; every other mesh is small enough.
    return [p for p in paths if p.stat().st_size < 3_500_000]


@pytest.mark.parametrize("name,V,F", list(generated()), ids=lambda x: x if isinstance(x, str) else "")
def test_topology_matches_numpy_generated(name, V, F):
    assert_same_topology(igl_backend().topology(F, len(V)), Topology(F, len(V)))


@pytest.mark.parametrize("path", _repo_mesh_paths(), ids=lambda p: p.name)
def test_topology_matches_numpy_repo_meshes(path):
    V, polys = read_mesh(path)
    F, _ = triangulate(polys)
    try:
        ref = Topology(F, len(V))
    except MeshError as exc:
        with pytest.raises(MeshError) as got:
            igl_backend().topology(F, len(V))
        assert str(got.value) == str(exc)
        return
    assert_same_topology(igl_backend().topology(F, len(V)), ref)


def test_topology_bench_cases():
    from bench.cases import get_case

    for name in ("sphere", "squarespike", "tube", "bunny_grow"):
        c = get_case(name)
        assert_same_topology(igl_backend().topology(c.triangles, len(c.vertices)),
                             Topology(c.triangles, len(c.vertices)))


@pytest.mark.parametrize("F,n", [
    (np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]]), 5),            # non-manifold edge
    (np.array([[0, 1, 2], [0, 1, 3]]), 4),                        # inconsistent orientation
    (np.array([[0, 1, 2], [0, 1, 2]]), 3),                        # duplicate face
    (np.array([[0, 1, 2], [1, 2, 9]]), 4),                        # index out of range
    (np.array([[0, 1, 1], [0, 1, 2]]), 3),                        # repeated vertex
    (np.array([[0, 1, 2.5]]), 3),                                 # not integers
    (np.zeros((0, 3), dtype=np.int64), 0),                        # empty: no error
    (np.array([[0.0, 1.0, 2.0]]), 3),                             # integral floats accepted
])
def test_topology_errors_and_edge_cases_match_numpy(F, n):
    try:
        ref = Topology(F, n)
    except MeshError as exc:
        with pytest.raises(MeshError) as got:
            igl_backend().topology(F, n)
        assert str(got.value) == str(exc)
        assert {k: np.asarray(v).tolist() for k, v in got.value.elements.items()} == \
               {k: np.asarray(v).tolist() for k, v in exc.elements.items()}
        return
    assert_same_topology(igl_backend().topology(F, n), ref)


# ---------------------------------------------------------------------------------------------
# factor / solve


def spd(n, seed=0, shift=0.0):
    rng = np.random.default_rng(seed)
    A = sp.random(n, n, density=4.0 / n, random_state=rng)
    K = (A @ A.T + sp.identity(n) * (0.5 - shift)).tocsr()
    return K


@pytest.mark.parametrize("shift", [0.0, 3.0])  # SPD, then indefinite
def test_factor_matches_superlu(shift):
    K = spd(300, shift=shift)
    b = np.random.default_rng(3).standard_normal((300, 4))
    be = igl_backend()
    f = be.factor(K)
    ref = PythonBackend().factor(K)
    for rhs in (b, b[:, 0]):
        x = f.solve(rhs)
        assert x.shape == rhs.shape
        np.testing.assert_allclose(x, ref.solve(rhs), rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(K @ x, rhs, atol=1e-8)
    # one factorization, reused for every solve
    assert be.stats["calls"]["min_quad_with_fixed_solve"]["count"] == 2
    assert f.kind == ("llt" if shift == 0 else "lu")


def test_factor_singular_raises():
    K = spd(50).tolil()
    K[:, 7] = 0
    K[7, :] = 0
    with pytest.raises(SingularMatrix):
        igl_backend().factor(K.tocsr()).solve(np.ones(50))
    with pytest.raises(SingularMatrix):
        PythonBackend().factor(K.tocsr()).solve(np.ones(50))


def test_indefinite_zero_diagonal_uses_lu():
    # Symmetric indefinite, zero diagonal: no Cholesky; libigl's pd=False path is a pivoted LU.
    K = sp.csr_matrix(np.array([[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 2], [0, 0, 2, 0.0]]))
    be = igl_backend()
    f = be.factor(K)
    x = f.solve(np.array([1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_allclose(K @ x, [1.0, 2.0, 3.0, 4.0])
    assert f.kind == "lu" and be.stats["lu"] == 1 and be.stats["superlu_fallback"] == 0


def test_singular_falls_back_to_superlu_and_raises():
    K = sp.csr_matrix(np.array([[1.0, 1.0, 0], [1.0, 1.0, 0], [0, 0, 2.0]]))
    be = igl_backend()
    with pytest.raises(SingularMatrix):
        be.factor(K).solve(np.array([1.0, 0.0, 1.0]))  # not in the range of K
    assert be.stats["superlu_fallback"] == 1


def test_igl_holds_the_gil_during_a_factorization():
    """The reason ``auto`` keeps SuperLU in the loop: a Python thread stalls during an igl call."""
    m = 110
    T = sp.diags([4 * np.ones(m), -np.ones(m - 1), -np.ones(m - 1)], [0, 1, -1])
    K = (sp.kron(sp.identity(m), T) + sp.kron(T, sp.identity(m)) + sp.kron(sp.diags(
        [np.ones(m - 2), np.ones(m - 2)], [2, -2]), sp.identity(m))).tocsr() + 10 * sp.identity(m * m)
    ticks, stop = [], threading.Event()

    def spin():
        while not stop.is_set():
            ticks.append(time.perf_counter())

    be = igl_backend()
    th = threading.Thread(target=spin)
    th.start()
    try:
        time.sleep(0.02)
        be.factor(K)
    finally:
        stop.set()
        th.join()
    call = be.stats["calls"]["min_quad_with_fixed_precompute"]["max_seconds"]
    if call < 0.02:
        pytest.skip(f"factorization too fast to observe ({call:.4f} s)")
    gap = np.diff(np.array(ticks)).max()
    # the spinning thread made no progress for (about) the whole libigl call
    assert gap >= 0.5 * call, (gap, call)


# ---------------------------------------------------------------------------------------------
# geometry and metrics


def test_normals_areas_alignment_metrics_match_numpy():
    from bench import metrics
    from bench.cases import icosphere

    from plastic_deform.solver.forms import face_normals
    from plastic_deform.solver.linalg import rodrigues

    V, F = icosphere(2)
    rng = np.random.default_rng(5)
    X = V * (1 + 0.1 * rng.random((len(V), 1)))
    be, py = igl_backend(), PythonBackend()
    np.testing.assert_allclose(be.face_normals(X, F), face_normals(X, F), atol=1e-14)
    np.testing.assert_allclose(be.face_normals(X, F), py.face_normals(X, F), atol=1e-14)
    np.testing.assert_allclose(be.double_areas(X, F), py.double_areas(X, F), rtol=1e-12)
    Q = rodrigues(np.array([0.3, -1.2, 0.7]))
    t = np.array([1.0, -2.0, 0.5])
    w = rng.random(len(X)) + 0.1
    Qf, tf = be.rigid_fit(X, X @ Q.T + t, w)
    np.testing.assert_allclose(Qf, Q, atol=1e-12)
    np.testing.assert_allclose(tf, t, atol=1e-12)
    np.testing.assert_allclose(be.cotangent_laplacian_vectors(X, F),
                               metrics.cotangent_laplacian_vectors(X, F), atol=1e-12)
    for kind in ("voronoi", "barycentric"):
        np.testing.assert_allclose(be.vertex_areas(X, F, kind), metrics.vertex_areas(X, F, kind),
                                   rtol=1e-12, atol=1e-15)


def test_self_intersections_match_numpy():
    from bench import metrics
    from bench.cases import icosphere

    V, F = icosphere(2)
    be = igl_backend()
    assert be.self_intersections(V, F) == metrics.self_intersections(V, F) == 0
    # a second, shifted copy cuts through the first
    V2 = np.concatenate([V, V + [0.5, 0.1, 0.05]])
    F2 = np.concatenate([F, F + len(V)])
    n_ref, p_ref = metrics.self_intersections(V2, F2, return_pairs=True)
    n, p = be.self_intersections(V2, F2, return_pairs=True)
    assert n == n_ref > 0
    assert {tuple(r) for r in np.sort(p, 1)} == {tuple(r) for r in np.sort(p_ref, 1)}


# ---------------------------------------------------------------------------------------------
# selection


def test_get_backend_names(monkeypatch):
    monkeypatch.delenv(BACKEND_ENV, raising=False)
    assert get_backend("python").name == "python"
    assert get_backend("igl").name == "igl"
    auto = get_backend("auto")
    if cholmod_import_error() is None:
        assert auto.name == "igl+cholmod" and auto.factorization == "cholmod"
    else:
        assert auto.name == "igl+superlu" and auto.factorization == "scipy"
    monkeypatch.setenv(BACKEND_ENV, "python")
    assert get_backend().name == "python" and get_backend("igl").name == "igl"
    monkeypatch.setenv(BACKEND_ENV, "igl")
    assert get_backend().name == "igl" and get_backend("python").name == "python"
    monkeypatch.setenv(BACKEND_ENV, "cuda")
    with pytest.raises(ValueError, match="PLASTIC_DEFORM_BACKEND"):
        get_backend()
    with pytest.raises(ValueError, match="unknown backend"):
        get_backend("cuda")


# ---------------------------------------------------------------------------------------------
# same deformation on both paths


def _solve(case, backend, **kw):
    from plastic_deform.solver import Settings, solve

    s = Settings(backend=backend, **kw)
    return solve(case.vertices, case.triangles, case.landmarks, case.targets, case.fixed, s)


@pytest.mark.parametrize("name", ["sphere", "squarespike"])
def test_same_deformation_on_both_paths(name, monkeypatch):
    """The solved shapes agree. Compared where the solve ends: the LM step is an inexact CG
    solve, and round-off can end one path's CG an iteration earlier than the other's, which
    the following iterations correct."""
    from bench.cases import get_case

    monkeypatch.delenv(BACKEND_ENV, raising=False)  # "auto" here means the shipped default
    from bench.metrics import bbox_diagonal

    case = get_case(name)
    ref = _solve(case, "python")
    assert ref.converged
    diag = bbox_diagonal(case.vertices)
    for backend in ("igl", "auto"):
        r = _solve(case, backend)
        assert r.backend == get_backend(backend).name
        assert abs(len(r.iterations) - len(ref.iterations)) <= 1
        assert np.abs(r.vertices - ref.vertices).max() <= 1e-6 * diag, backend


@pytest.mark.parametrize("seed", range(6))
def test_topology_matches_numpy_random_pieces(seed):
    """Random subsets of a sphere: boundaries, holes, bowtie vertices, many components,
    unreferenced vertices, shuffled triangle order and rotated corners."""
    from bench.cases import icosphere

    rng = np.random.default_rng(seed)
    V, F = icosphere(2)
    F = F[rng.random(len(F)) < 0.6]
    F = F[rng.permutation(len(F))]
    F = np.roll(F, rng.integers(0, 3), axis=1)
    igl_t, np_t = igl_backend().topology(F, len(V)), Topology(F, len(V))
    assert_same_topology(igl_t, np_t)
    assert np_t.n_components > 1


def _generated_problems():
    from bench.cases import grid_plate, icosphere, open_tube

    V, F = open_tube(rings=9, segments=10, length=2.0, radius=0.5)
    yield "tube_arch", V, F, np.arange(40, 50), V[40:50] + [0, 0, 0.3], np.r_[0:10, 80:90]
    V, F = grid_plate(9)
    yield "plate_corner", V, F, np.array([80]), V[[80]] + [0, 0, 0.2], np.arange(9)
    V, F = icosphere(2)
    lm = np.array([int(np.argmax(V[:, 2])), int(np.argmin(V[:, 2]))])
    yield "sphere_free", V, F, lm, V[lm] * 1.3, np.zeros(0, dtype=np.int64)
    # two parts: a plate pulled by one landmark, and a sphere with only an anchor
    V1, F1 = grid_plate(7)
    V2, F2 = icosphere(1)
    V = np.concatenate([V1, V2 + 3.0])
    F = np.concatenate([F1, F2 + len(V1)])
    yield "two_parts", V, F, np.array([24]), V[[24]] + [0, 0, 0.2], np.r_[0:7, len(V1)]


@pytest.mark.parametrize("problem", list(_generated_problems()), ids=lambda p: p[0])
def test_same_deformation_generated_meshes(problem):
    from plastic_deform.solver import Settings, solve

    _, V, F, lm, tg, fixed = problem
    diag = np.linalg.norm(V.max(0) - V.min(0))
    out = {b: solve(V, F, lm, tg, fixed, Settings(backend=b, max_iters=3)) for b in ("python", "igl")}
    dx = np.abs(out["igl"].vertices - out["python"].vertices).max()
    assert dx <= 1e-6 * diag, dx
    assert np.abs(out["python"].vertices - V).max() > 1e-3 * diag  # it did deform
