"""solver/mesh.py: reading, writing, triangulation, topology, validation."""

import time

import numpy as np
import pytest

from plastic_deform.solver.errors import (DegenerateError, LandmarkError, MeshError, NonManifoldError,
                                          OrientationError, SolverError)
from plastic_deform.solver.mesh import (
    Topology,
    check_geometry,
    check_landmarks,
    check_referenced,
    read_mesh,
    triangulate,
    write_obj,
    write_off,
)

from solver_meshes import flat_grid

# ---------------------------------------------------------------------------------------------
# helpers


TET = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])


def assert_topology_invariants(topo):
    """Properties that must hold for any valid Topology, checked element by element."""
    f, nb, sl, op = topo.faces, topo.neighbors, topo.neighbor_slot, topo.opposite
    m = len(f)
    for t in range(m):
        for e in range(3):
            a, b = f[t, (e + 1) % 3], f[t, (e + 2) % 3]
            u = nb[t, e]
            if u < 0:
                assert sl[t, e] == -1 and op[t, e] == -1
                continue
            s = sl[t, e]
            assert nb[u, s] == t and sl[u, s] == e
            # the neighbor runs the shared edge the other way round
            assert (f[u, (s + 1) % 3], f[u, (s + 2) % 3]) == (b, a)
            assert op[t, e] == f[u, s] and op[t, e] not in (a, b)
    # edges: unique, sorted pairs, one per face edge
    assert np.all(topo.edges[:, 0] < topo.edges[:, 1])
    assert len(np.unique(topo.edges, axis=0)) == len(topo.edges)
    for t in range(m):
        for e in range(3):
            a, b = sorted((f[t, (e + 1) % 3], f[t, (e + 2) % 3]))
            assert tuple(topo.edges[topo.face_edges[t, e]]) == (a, b)
    n_bnd = int((nb < 0).sum())
    assert len(topo.boundary_edges) == n_bnd
    assert 2 * len(topo.edges) == 3 * m + n_bnd
    for arr in (f, nb, sl, op, topo.edges, topo.boundary_edges, topo.face_component, topo.vertex_component):
        assert arr.dtype == np.int64


# ---------------------------------------------------------------------------------------------
# real meshes

REAL = {  # file: (V, F, boundary edges); counts from data/meshes/SOURCES.md
    "botsch_sorkine_2008/bar.off": (6084, 12106, 60),
    "botsch_sorkine_2008/cactus.off": (5261, 10518, 0),
    "botsch_sorkine_2008/cylinder.off": (4802, 9600, 0),
    "botsch_sorkine_2008/plane.off": (40401, 80000, 800),
    "libigl_tutorial_data/beetle.off": (19887, 38656, 1136),
    "libigl_tutorial_data/bunny.off": (3485, 6966, 0),
    "libigl_tutorial_data/armadillo.obj": (43243, 86482, 0),
    "smgp_course/woody-hi.off": (2642, 5040, 242),
    "common_3d_test_models/beetle.obj": (1148, 2053, None),  # non-manifold, see below
}


def _first_vertex_line(path):
    for line in path.read_text().splitlines():
        parts = line.split()
        if path.suffix == ".obj" and parts[:1] == ["v"]:
            return [float(x) for x in parts[1:4]]
    lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    return [float(x) for x in lines[2].split()[:3]]


@pytest.mark.parametrize("name", sorted(REAL))
def test_real_meshes_read(meshes, name):
    n_v, n_f, n_bnd = REAL[name]
    path = meshes / name
    v, polys = read_mesh(path)
    assert v.shape == (n_v, 3) and v.dtype == np.float64
    assert len(polys) == n_f and all(len(p) == 3 for p in polys)
    np.testing.assert_array_equal(v[0], _first_vertex_line(path))
    assert np.isfinite(v).all()
    tris, _ = triangulate(polys)
    assert tris.shape == (n_f, 3)
    if n_bnd is None:
        return
    topo = Topology(tris, len(v))
    assert len(topo.boundary_edges) == n_bnd
    assert topo.n_components == 1
    assert len(topo.nonmanifold_vertices) == 0
    assert topo.referenced.all()
    check_geometry(v, tris)


def test_beetle_obj_nonmanifold_edges(meshes):
    v, polys = read_mesh(meshes / "common_3d_test_models/beetle.obj")
    tris, _ = triangulate(polys)
    with pytest.raises(MeshError, match="47 non-manifold edges") as info:
        Topology(tris, len(v))
    edges = info.value.elements["edges"]
    assert edges.shape == (47, 2)
    # independent count: undirected edges used by more than two triangles
    und = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(und, axis=0, return_counts=True)
    np.testing.assert_array_equal(np.sort(edges, axis=1), uniq[counts > 2])


def test_large_mesh_is_fast():
    v, t = flat_grid(250, 200)  # 100k triangles
    rng = np.random.default_rng(0)
    t = t[rng.permutation(len(t))]
    start = time.process_time()        # CPU time: a busy machine does not stretch it
    topo = Topology(t, len(v))
    check_geometry(v, t)
    tri, _ = triangulate(list(t))
    elapsed = time.process_time() - start
    assert topo.n_components == 1 and len(topo.boundary_edges) == 2 * (250 + 200)
    assert elapsed < 2.0, f"Topology + check_geometry + triangulate took {elapsed:.2f} s CPU on 100k triangles"


# ---------------------------------------------------------------------------------------------
# reading and writing


def test_obj_features(tmp_path):
    p = tmp_path / "m.OBJ"  # extension is case-insensitive
    p.write_text(
        "# comment\nmtllib x.mtl\no thing\ng grp\n"
        "v 0 0 0\nv 1 0 0\nv 1 1 0\n"
        "vt 0 0\nvn 0 0 1\ns off\nusemtl mat\n"
        "f 1/1/1 2/2/1 3//1\n"
        "v 0 1 0 1.0\n"  # optional w is ignored
        "f -4 -2 -1\n"  # relative: vertices 1, 3, 4
        "v 2 0 0\nv 2 1 0\n"
        "f 2/1 5/1 6/1 3/1\n"  # quad
        "l 1 2\n"
    )
    v, polys = read_mesh(p)
    np.testing.assert_array_equal(v, [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0]])
    assert [p.tolist() for p in polys] == [[0, 1, 2], [0, 2, 3], [1, 4, 5, 2]]
    assert all(p.dtype == np.int64 for p in polys)


def test_off_variants(tmp_path):
    p = tmp_path / "m.Off"
    p.write_text("OFF 4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 3\n")
    v, polys = read_mesh(p)
    assert v.shape == (4, 3) and [q.tolist() for q in polys] == [[0, 1, 2], [0, 2, 3]]

    p = tmp_path / "c.off"
    p.write_text(
        "COFF\n# a comment line\n\n5 2 8   # counts\n"
        "0 0 0 255 0 0 255\n1 0 0 255 0 0 255\n1 1 0 0 0 0 0\n0 1 0 1 1 1 1\n3 3 3 9 9 9 9\n"
        "4 0 1 2 3 255 0 0\n"  # quad with a face color
        "3 1 4 2\n"
    )
    v, polys = read_mesh(p)
    np.testing.assert_array_equal(v[4], [3, 3, 3])
    assert [q.tolist() for q in polys] == [[0, 1, 2, 3], [1, 4, 2]]

    p = tmp_path / "n.off"
    p.write_text("NOFF\n3 1 0\n0 0 0 0 0 1\n1 0 0 0 0 1\n0 1 0 0 0 1\n3 0 1 2\n")
    v, polys = read_mesh(p)
    assert v.shape == (3, 3) and polys[0].tolist() == [0, 1, 2]


@pytest.mark.parametrize(
    "name, text, pattern",
    [
        ("a.obj", "v 0 0 0\nv 1 0 x\n", r"a\.obj:2: bad vertex coordinates"),
        ("a.obj", "v 0 0\n", r":1: vertex needs 3 coordinates"),
        ("a.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", r":4: face index 0"),
        ("a.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", r":4: face index 4 out of range"),
        ("a.obj", "v 0 0 0\nv 1 0 0\nf 1 2 -3\n", r":3: face index -3 out of range"),
        ("a.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf 1 2\n", r":5: face with 2 vertices"),
        ("a.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 a 3\n", r":4: bad face index 'a'"),
        ("a.off", "", r"empty OFF file"),
        ("a.off", "PLY\n", r":1: not an OFF file"),
        ("a.off", "4OFF\n", r":1: unsupported OFF variant"),
        ("a.off", "OFF\n3\n", r":2: bad OFF counts line"),
        ("a.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n", r"ends after 2 of 3 vertices"),
        ("a.off", "OFF\n3 1 0\n0 0 0\n1 0\n0 1 0\n", r":4: bad vertex line"),
        ("a.off", "OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", r"ends after 1 of 2 faces"),
        ("a.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n", r":6: face with 2 vertices"),
        ("a.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1\n", r":6: bad face line"),
        ("a.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n", r":6: face index 3 out of range"),
        ("a.stl", "solid\n", r"unsupported mesh format"),
    ],
)
def test_malformed_files(tmp_path, name, text, pattern):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(MeshError, match=pattern):
        read_mesh(p)


def test_missing_file(tmp_path):
    with pytest.raises(MeshError, match="cannot read mesh"):
        read_mesh(tmp_path / "nope.obj")
    assert issubclass(MeshError, ValueError) and issubclass(MeshError, SolverError)


def test_obj_round_trip_exact(tmp_path):
    rng = np.random.default_rng(1)
    v = rng.standard_normal((50, 3)) * np.logspace(-300, 300, 50)[:, None]
    v[0] = [0.1, 1 / 3, -2.0 / 7]
    polys = [np.array([0, 1, 2]), np.array([2, 3, 4, 5]), np.arange(6, 50)]
    p = tmp_path / "out.obj"
    write_obj(p, v, polys)
    v2, polys2 = read_mesh(p)
    np.testing.assert_array_equal(v2, v)  # bitwise: repr round-trips float64
    assert [q.tolist() for q in polys2] == [q.tolist() for q in polys]
    assert not list(tmp_path.glob("*.tmp*"))  # no temp file left behind


def test_off_to_obj_round_trip(meshes, tmp_path):
    v, polys = read_mesh(meshes / "libigl_tutorial_data/bunny.off")
    write_obj(tmp_path / "b.obj", v, polys)
    v2, polys2 = read_mesh(tmp_path / "b.obj")
    np.testing.assert_array_equal(v2, v)
    np.testing.assert_array_equal(np.array(polys2), np.array(polys))
    write_off(tmp_path / "b.off", v2, polys2)
    v3, polys3 = read_mesh(tmp_path / "b.off")
    np.testing.assert_array_equal(v3, v)
    np.testing.assert_array_equal(np.array(polys3), np.array(polys))


def test_write_accepts_triangle_array(tmp_path):
    v, t = flat_grid(2, 2)
    write_obj(tmp_path / "g.obj", v, t)
    v2, p2 = read_mesh(tmp_path / "g.obj")
    np.testing.assert_array_equal(np.array(p2), t)


# ---------------------------------------------------------------------------------------------
# triangulation


def test_triangulate_mixed():
    polys = [[0, 1, 2], [3, 4, 5, 6], [7, 8, 9, 10, 11]]
    tris, poly_of = triangulate(polys)
    np.testing.assert_array_equal(
        tris, [[0, 1, 2], [3, 4, 5], [3, 5, 6], [7, 8, 9], [7, 9, 10], [7, 10, 11]]
    )
    np.testing.assert_array_equal(poly_of, [0, 1, 1, 2, 2, 2])
    assert tris.dtype == np.int64 and poly_of.dtype == np.int64


def test_triangulate_arrays():
    quads = np.array([[0, 1, 2, 3], [4, 5, 6, 7]])
    tris, poly_of = triangulate(quads)
    np.testing.assert_array_equal(tris, [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    np.testing.assert_array_equal(poly_of, [0, 0, 1, 1])
    t = np.array([[0, 1, 2], [2, 1, 3]])
    tris, poly_of = triangulate(t)
    np.testing.assert_array_equal(tris, t)
    np.testing.assert_array_equal(poly_of, [0, 1])
    tris, poly_of = triangulate([])
    assert tris.shape == (0, 3) and poly_of.shape == (0,)


def test_triangulated_quad_mesh_is_consistent():
    # a 3x2 quad grid, fan-triangulated, keeps the orientation
    nx, ny = 3, 2
    quads = [[i * (ny + 1) + j, (i + 1) * (ny + 1) + j, (i + 1) * (ny + 1) + j + 1, i * (ny + 1) + j + 1]
             for i in range(nx) for j in range(ny)]
    tris, _ = triangulate(quads)
    topo = Topology(tris, (nx + 1) * (ny + 1))
    assert len(topo.boundary_edges) == 2 * (nx + ny)
    assert_topology_invariants(topo)


def test_triangulate_rejects_short_polygons():
    with pytest.raises(MeshError, match="2 polygons with fewer than 3") as info:
        triangulate([[0, 1, 2], [0, 1], [3, 4, 5, 6], []])
    np.testing.assert_array_equal(info.value.elements["polygons"], [1, 3])


# ---------------------------------------------------------------------------------------------
# topology on small meshes


def test_tetrahedron():
    topo = Topology(TET, 4)
    assert_topology_invariants(topo)
    assert (topo.neighbors >= 0).all()
    assert len(topo.boundary_edges) == 0 and len(topo.edges) == 6
    assert topo.n_components == 1 and topo.vertex_component.tolist() == [0, 0, 0, 0]
    assert len(topo.nonmanifold_vertices) == 0
    # every face of a tetrahedron is adjacent to the three others
    for t in range(4):
        assert sorted(topo.neighbors[t]) == sorted(set(range(4)) - {t})
        # the opposite vertex across edge e of a tetrahedron is the 4th vertex, never in face t
        assert set(topo.opposite[t]) == set(range(4)) - set(TET[t])


def test_single_quad_split():
    topo = Topology([[0, 1, 2], [0, 2, 3]], 4)
    assert_topology_invariants(topo)
    assert topo.neighbors.tolist() == [[-1, 1, -1], [-1, -1, 0]]
    assert topo.neighbor_slot.tolist() == [[-1, 2, -1], [-1, -1, 1]]
    assert topo.opposite.tolist() == [[-1, 3, -1], [-1, -1, 1]]
    assert topo.boundary_edges.tolist() == [[1, 2], [0, 1], [2, 3], [3, 0]]
    assert topo.edges.tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [2, 3]]
    assert topo.boundary_vertices.tolist() == [0, 1, 2, 3]


def test_strip_with_boundary():
    v, t = flat_grid(5, 1)
    topo = Topology(t, len(v))
    assert_topology_invariants(topo)
    assert len(topo.boundary_edges) == 2 * (5 + 1)
    assert len(topo.edges) == len(v) + len(t) - 1  # Euler: V - E + F = 1 for a disk
    # the boundary runs with the orientation: each vertex starts exactly one boundary edge
    assert sorted(topo.boundary_edges[:, 0]) == sorted(topo.boundary_edges[:, 1]) == list(range(len(v)))


def test_two_components_and_unreferenced_vertex():
    v, t = flat_grid(2, 2)  # 9 vertices
    t2 = TET + 10  # vertices 10..13; vertex 9 unreferenced
    tris = np.concatenate([t2[:2], t, t2[2:]])
    topo = Topology(tris, 14)
    assert_topology_invariants(topo)
    assert topo.n_components == 2
    comp = topo.face_component
    assert comp[0] == comp[1] == comp[-1] == comp[-2] == 0  # numbered by first triangle
    assert (comp[2:-2] == 1).all()
    assert topo.vertex_component.tolist() == [1] * 9 + [-1] + [0] * 4
    assert topo.referenced.tolist() == [True] * 9 + [False] + [True] * 4


def test_bowtie():
    # two triangles touching at vertex 2 only
    topo = Topology([[0, 1, 2], [2, 3, 4]], 5)
    assert_topology_invariants(topo)
    assert topo.nonmanifold_vertices.tolist() == [2]
    assert topo.fans_per_vertex.tolist() == [1, 1, 2, 1, 1]
    assert topo.n_components == 2
    assert topo.vertex_component.tolist() == [0, 0, 0, 1, 1]  # smallest label at the bowtie


def test_pinched_strip_one_component():
    # a strip whose last triangle touches the first at vertex 0: one component, two fans at 0
    tris = [[0, 1, 2], [1, 3, 2], [2, 3, 4], [3, 5, 4], [4, 5, 0]]
    topo = Topology(tris, 6)
    assert_topology_invariants(topo)
    assert topo.n_components == 1
    assert topo.nonmanifold_vertices.tolist() == [0]


def test_closed_fan_is_manifold():
    # an octahedron: every vertex has one closed fan
    tris = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    topo = Topology(tris, 6)
    assert_topology_invariants(topo)
    assert len(topo.boundary_edges) == 0 and len(topo.nonmanifold_vertices) == 0
    assert topo.fans_per_vertex.tolist() == [1] * 6


def _brute_fans(tris, n):
    fans = np.zeros(n, dtype=int)
    for vtx in range(n):
        inc = [i for i, t in enumerate(tris) if vtx in t]
        parent = {i: i for i in inc}

        def find(i):
            while parent[i] != i:
                i = parent[i]
            return i

        for a in inc:
            for b in inc:
                if a < b and len(set(tris[a]) & set(tris[b])) == 2:
                    parent[find(a)] = find(b)
        fans[vtx] = len({find(i) for i in inc})
    return fans


def test_random_holes_components_and_fans_match_brute_force():
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rng = np.random.default_rng(3)
    v, t = flat_grid(9, 8)
    for trial in range(4):
        keep = rng.random(len(t)) < 0.55  # many holes: bowties and several components
        tris = t[keep][rng.permutation(keep.sum())]
        topo = Topology(tris, len(v))
        assert_topology_invariants(topo)
        nb = topo.neighbors
        rows = np.repeat(np.arange(len(tris)), 3)[nb.ravel() >= 0]
        adj = coo_matrix((np.ones(len(rows)), (rows, nb.ravel()[nb.ravel() >= 0])), shape=(len(tris),) * 2)
        n_c, labels = connected_components(adj, directed=False)
        assert topo.n_components == n_c
        # same partition (labels may be permuted)
        pairs = np.unique(np.stack([labels, topo.face_component], 1), axis=0)
        assert len(pairs) == n_c
        np.testing.assert_array_equal(topo.fans_per_vertex, _brute_fans(tris.tolist(), len(v)))


# ---------------------------------------------------------------------------------------------
# topology errors


def test_nonmanifold_edge():
    with pytest.raises(NonManifoldError, match="1 non-manifold edges") as info:
        Topology([[0, 1, 2], [1, 0, 3], [1, 0, 4], [5, 6, 7]], 8)
    assert info.value.elements["edges"].tolist() == [[0, 1]]


def test_inconsistent_orientation():
    with pytest.raises(OrientationError, match="inconsistent orientation") as info:
        Topology([[0, 1, 2], [0, 2, 3], [4, 5, 0], [2, 3, 6]], 7)
    assert info.value.elements["edges"].tolist() == [[2, 3]]


def test_repeated_vertex():
    with pytest.raises(DegenerateError, match="1 triangles repeat a vertex: 1") as info:
        Topology([[0, 1, 2], [2, 1, 2], [0, 2, 3]], 4)
    assert info.value.elements["triangles"].tolist() == [1]


def test_index_out_of_range():
    with pytest.raises(MeshError, match="out of range") as info:
        Topology([[0, 1, 2], [0, 2, 4], [-1, 0, 1]], 4)
    assert info.value.elements["triangles"].tolist() == [1, 2]


def test_bad_shape():
    with pytest.raises(MeshError, match=r"\(m, 3\)"):
        Topology([[0, 1, 2, 3]], 4)
    with pytest.raises(MeshError, match="integers"):
        Topology([[0, 1, 2.5]], 4)


def test_empty_topology():
    topo = Topology(np.zeros((0, 3), dtype=int), 3)
    assert topo.n_components == 0 and topo.vertex_component.tolist() == [-1, -1, -1]
    assert topo.edges.shape == (0, 2) and topo.boundary_edges.shape == (0, 2)


# ---------------------------------------------------------------------------------------------
# geometry checks


def test_check_geometry_ok_and_scale_free():
    v, t = flat_grid(4, 3)
    for scale in (1e-9, 1.0, 1e9):
        assert check_geometry(v * scale, t) is None


def test_check_geometry_nonfinite():
    v, t = flat_grid(2, 2)
    v = np.vstack([v, [np.nan, 0, 0]])  # unreferenced NaN vertex: allowed
    check_geometry(v, t)
    v[4, 1] = np.inf
    v[7, 0] = np.nan
    with pytest.raises(MeshError, match="2 vertices with non-finite coordinates: 4, 7") as info:
        check_geometry(v, t)
    assert info.value.elements["vertices"].tolist() == [4, 7]


def test_check_geometry_degenerate():
    v, t = flat_grid(3, 3)
    v = v * 1e-3
    v = np.vstack([v, v[0], (v[0] + v[1]) / 2, v[0] + [0, 1e-3 * 1e-13, 0]])
    n = len(v) - 3
    tris = np.vstack([t, [[0, 5, n]], [[0, n + 1, 1]], [[0, 4, n + 2]]])
    with pytest.raises(DegenerateError, match="3 degenerate") as info:
        check_geometry(v, tris)
    assert info.value.elements["triangles"].tolist() == [len(t), len(t) + 1, len(t) + 2]


# ---------------------------------------------------------------------------------------------
# landmarks


def test_check_landmarks_normalizes():
    W, tg, fx, w, _ = check_landmarks(10, [3, 5], [[0, 0, 1], [1, 2, 3]], fixed=[0, 2, 0])
    assert fx.dtype == np.int64 and tg.dtype == w.dtype == np.float64
    assert W.toarray().tolist() == np.eye(10)[[3, 5]].tolist()     # rows of the identity
    assert fx.tolist() == [0, 2] and w.tolist() == [1, 1]
    assert tg.shape == (2, 3)
    lm, tg, fx, w, _ = check_landmarks(10, np.array([7]), [1, 2, 3], weights=2)
    assert tg.tolist() == [[1, 2, 3]] and w.tolist() == [2.0] and fx.tolist() == []


def test_duplicate_landmark_same_target_merged():
    W, tg, fx, w, _ = check_landmarks(10, [5, 3, 5], [[1, 1, 1], [0, 0, 0], [1, 1, 1]])
    assert W.indices.tolist() == [5, 3] and tg.tolist() == [[1, 1, 1], [0, 0, 0]]


@pytest.mark.parametrize(
    "args, kwargs, pattern, kind, expected",
    [
        ((10, [], []), {}, "nothing to solve for", None, None),
        ((10, [], []), {"fixed": [1, 2]}, "no landmarks", "vertices", [1, 2]),
        ((10, [1, 10, -1], np.zeros((3, 3))), {}, "2 landmarks with vertex index out of range", "landmarks", [1, 2]),
        ((10, [1], [[0, 0, 0]]), {"fixed": [3, 12]}, "fixed vertex indices out of range", "vertices", [12]),
        ((10, [1, 2, 4], [[0, 0, 0], [np.nan, 0, 0], [0, np.inf, 0]]), {}, "2 landmarks with non-finite", "landmarks", [1, 2]),
        ((10, [1, 4, 1], [[0, 0, 0], [1, 1, 1], [0, 0, 1e-9]]), {}, "different targets", "vertices", [1]),
        ((10, [1, 4, 1], np.zeros((3, 3))), {"weights": [1, 1, 2]}, "different targets or weights", "vertices", [1]),
        ((10, [1, 2, 3], np.zeros((3, 3))), {"weights": [1, -1, np.nan]}, "negative or non-finite weights", "landmarks", [1, 2]),
        ((10, [5, 6], np.zeros((2, 3))), {"fixed": [0, 5]}, "vertex 5 is both a landmark and fixed", "vertices", [5]),
        ((10, [1, 2], np.zeros((3, 3))), {}, r"targets must have shape \(2, 3\)", None, None),
        ((10, [1, 2], np.zeros((2, 2))), {}, r"targets must have shape", None, None),
        ((10, [1, 2], np.zeros((2, 3))), {"weights": [1, 2, 3]}, r"weights must have shape \(2,\)", None, None),
        ((10, [[1, 2]], np.zeros((2, 3))), {}, "1-D", None, None),
        ((10, [1.5], np.zeros((1, 3))), {}, "integer", "landmarks", [0]),
        ((10, [1], np.zeros((1, 3))), {"referenced": np.arange(10) != 1}, "belong to no triangle: 1", "vertices", [1]),
    ],
)
def test_check_landmarks_errors(args, kwargs, pattern, kind, expected):
    with pytest.raises(LandmarkError, match=pattern) as info:
        check_landmarks(*args, **kwargs)
    if kind is not None:
        assert info.value.elements[kind].tolist() == expected


def test_check_referenced_with_topology():
    topo = Topology([[0, 1, 2]], 5)
    check_referenced(topo, [0, 2])
    with pytest.raises(LandmarkError, match="2 landmarks on vertices that belong to no triangle: 3, 4"):
        check_referenced(topo, [4, 0, 3])
    # fixed vertices may be unreferenced
    check_landmarks(5, [1], [[0, 0, 0]], fixed=[4], referenced=topo.referenced)


def test_check_landmarks_non_numeric():
    with pytest.raises(LandmarkError, match="targets must be"):
        check_landmarks(10, [1], [["a", "b", "c"]])
    with pytest.raises(LandmarkError, match="weights must be"):
        check_landmarks(10, [1], [[0, 0, 0]], weights=["x"])
    with pytest.raises(LandmarkError, match="integer"):
        check_landmarks(10, [None], [[0, 0, 0]])
