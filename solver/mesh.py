"""Mesh input, topology and validation (numpy, vectorized; the landmark matrix is scipy.sparse).

- :func:`read_mesh` / :func:`write_obj` / :func:`write_off`: OBJ and OFF files, vertex order kept.
- :func:`triangulate`: fan triangulation of polygons (quads, n-gons), order preserving.
- :class:`Topology`: per-triangle neighbors in the conventions of docs/design.md §2 (edge ``e`` of a
  triangle is the edge *opposite* its local vertex ``e``), boundary, components; raises
  :class:`MeshError` for non-manifold edges, inconsistent orientation, repeated vertices.
- :func:`check_geometry`: non-finite coordinates, degenerate triangles.
- :func:`check_landmarks`: normalizes and validates landmarks and anchors (vertices or surface
  points), targets and weights.

Every error names the problem and carries the offending indices (``err.elements``).
"""

import os
import re

import numpy as np
import scipy.sparse as sp

from .errors import (DegenerateError, LandmarkError, MeshError, NonManifoldError, OrientationError,
                     list_some)

__all__ = [
    "read_mesh",
    "write_obj",
    "write_off",
    "triangulate",
    "Topology",
    "check_geometry",
    "check_landmarks",
    "check_referenced",
    "DEGENERATE_AREA_FACTOR",
]

#: A triangle is degenerate when its area < DEGENERATE_AREA_FACTOR * diag**2, where ``diag`` is
#: the bounding-box diagonal of the referenced vertices (scale-free: the same mesh in mm or km
#: gives the same verdict).
DEGENERATE_AREA_FACTOR = 1e-12

_OFF_HEADER = re.compile(r"^(ST)?C?N?OFF$")


# ---------------------------------------------------------------------------------------------
# Reading and writing
# ---------------------------------------------------------------------------------------------


def read_mesh(path):
    """Read an OBJ or OFF file (by extension, case-insensitive).

    Returns ``(vertices, polygons)``: ``vertices`` (n, 3) float64 in file order, ``polygons`` a
    list of 1-D int64 arrays of 0-based vertex indices, in file order. Raises :class:`MeshError`
    (with the line number) for unreadable or malformed files, faces with fewer than 3 vertices
    and face indices out of range.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".obj", ".off"):
        raise MeshError(f"{path}: unsupported mesh format {ext or '(no extension)'!r}; use .obj or .off")
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise MeshError(f"{path}: cannot read mesh: {exc.strerror or exc}") from exc
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    lines = text.splitlines()
    if ext == ".obj":
        return _parse_obj(lines, path)
    return _parse_off(lines, path)


def _parse_obj(lines, path):
    coords = []  # list of (x, y, z) tuples
    polygons = []
    for lineno, raw in enumerate(lines, 1):
        if not raw or raw[0] == "#":
            continue
        parts = raw.split()
        if not parts:
            continue
        key = parts[0]
        if key == "v":
            if len(parts) < 4:
                raise MeshError(f"{path}:{lineno}: vertex needs 3 coordinates: {raw.strip()!r}")
            try:
                coords.append((float(parts[1]), float(parts[2]), float(parts[3])))
            except ValueError:
                raise MeshError(f"{path}:{lineno}: bad vertex coordinates: {raw.strip()!r}") from None
        elif key == "f":
            n_v = len(coords)
            if len(parts) < 4:
                raise MeshError(
                    f"{path}:{lineno}: face with {len(parts) - 1} vertices (at least 3 needed)"
                )
            face = []
            for tok in parts[1:]:
                slash = tok.find("/")
                if slash >= 0:
                    tok = tok[:slash]
                try:
                    i = int(tok)
                except ValueError:
                    raise MeshError(f"{path}:{lineno}: bad face index {tok!r}") from None
                if i > 0:
                    i -= 1
                elif i < 0:
                    i += n_v  # relative to the vertices defined so far
                else:
                    raise MeshError(f"{path}:{lineno}: face index 0 (OBJ indices start at 1)")
                if not 0 <= i < n_v:
                    raise MeshError(
                        f"{path}:{lineno}: face index {tok} out of range ({n_v} vertices so far)"
                    )
                face.append(i)
            polygons.append(face)
        elif key.startswith("#"):
            continue
        # vt, vn, vp, o, g, s, usemtl, mtllib, l, p, ...: ignored
    return _finish(coords, polygons)


def _finish(coords, polygons):
    vertices = np.array(coords, dtype=np.float64).reshape(-1, 3)
    return vertices, [np.array(p, dtype=np.int64) for p in polygons]


def _off_lines(lines):
    """(lineno, tokens) of non-empty lines with comments removed."""
    for lineno, raw in enumerate(lines, 1):
        hash_ = raw.find("#")
        if hash_ >= 0:
            raw = raw[:hash_]
        parts = raw.split()
        if parts:
            yield lineno, parts


def _off_records(it, count, what, path):
    """The next ``count`` lines of ``it`` (vertex or face records); MeshError if the file ends
    before."""
    for done in range(count):
        try:
            yield next(it)
        except StopIteration:
            raise MeshError(f"{path}: OFF file ends after {done} of {count} {what}") from None


def _parse_off(lines, path):
    it = _off_lines(lines)
    try:
        lineno, parts = next(it)
    except StopIteration:
        raise MeshError(f"{path}: empty OFF file") from None
    head = parts[0].lstrip("\ufeff")
    # OFF, COFF, NOFF, CNOFF, STOFF, ...: extra per-vertex values (normals, colors) are ignored.
    if not _OFF_HEADER.match(head.upper()):
        if head.upper().endswith("OFF"):
            raise MeshError(f"{path}:{lineno}: unsupported OFF variant {head!r}")
        raise MeshError(f"{path}:{lineno}: not an OFF file (header {head!r})")
    counts = parts[1:]
    if not counts:
        try:
            lineno, counts = next(it)
        except StopIteration:
            raise MeshError(f"{path}:{lineno}: OFF file ends before the counts line") from None
    try:
        if len(counts) < 2:
            raise ValueError
        n_v, n_f = int(counts[0]), int(counts[1])
        if n_v < 0 or n_f < 0:
            raise ValueError
    except ValueError:
        raise MeshError(f"{path}:{lineno}: bad OFF counts line {' '.join(counts)!r}") from None

    coords = []
    for lineno, parts in _off_records(it, n_v, "vertices", path):
        try:
            if len(parts) < 3:
                raise ValueError
            coords.append((float(parts[0]), float(parts[1]), float(parts[2])))
        except ValueError:
            raise MeshError(
                f"{path}:{lineno}: bad vertex line {' '.join(parts)!r} (3 coordinates needed)"
            ) from None

    polygons = []
    for lineno, parts in _off_records(it, n_f, "faces", path):
        try:
            k = int(parts[0])
            if k < 0 or len(parts) < k + 1:
                raise ValueError
            face = [int(p) for p in parts[1 : k + 1]]  # trailing values (colors) ignored
        except ValueError:
            raise MeshError(f"{path}:{lineno}: bad face line {' '.join(parts)!r}") from None
        if k < 3:
            raise MeshError(f"{path}:{lineno}: face with {k} vertices (at least 3 needed)")
        for i in face:
            if not 0 <= i < n_v:
                raise MeshError(f"{path}:{lineno}: face index {i} out of range ({n_v} vertices)")
        polygons.append(face)
    return _finish(coords, polygons)


def _as_polygons(polygons):
    if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
        return [row for row in polygons.astype(np.int64)]
    return [np.asarray(p, dtype=np.int64).reshape(-1) for p in polygons]


def _atomic_write(path, text):
    path = os.fspath(path)
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def _vertex_text(vertices, prefix):
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    # repr of a Python float is the shortest string that round-trips float64 exactly.
    return "".join(f"{prefix}{x!r} {y!r} {z!r}\n" for x, y, z in vertices.tolist())


def write_obj(path, vertices, polygons):
    """Write an OBJ file: ``v`` lines that round-trip float64 exactly, 1-based ``f`` lines.

    The file is written to a temporary name beside ``path`` and moved into place atomically.
    """
    faces = "".join("f " + " ".join(str(i + 1) for i in p.tolist()) + "\n" for p in _as_polygons(polygons))
    _atomic_write(path, _vertex_text(vertices, "v ") + faces)


def write_off(path, vertices, polygons):
    """Write an OFF file (same guarantees as :func:`write_obj`)."""
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    polys = _as_polygons(polygons)
    faces = "".join(f"{len(p)} " + " ".join(map(str, p.tolist())) + "\n" for p in polys)
    _atomic_write(path, f"OFF\n{len(vertices)} {len(polys)} 0\n" + _vertex_text(vertices, "") + faces)


# ---------------------------------------------------------------------------------------------
# Triangulation
# ---------------------------------------------------------------------------------------------


def triangulate(polygons):
    """Fan-triangulate polygons: ``(p0, p_i, p_i+1)`` for ``i = 1 .. len(p) - 2``.

    ``polygons``: a list of index sequences or an (m, k) int array. Returns
    ``(triangles (T, 3) int64, polygon_of_triangle (T,) int64)``; triangles of polygon 0 come
    first, in fan order. Raises :class:`MeshError` (``polygons=``) for polygons with fewer than
    3 vertices.
    """
    if isinstance(polygons, np.ndarray) and polygons.ndim == 2:
        polys = polygons.astype(np.int64, copy=False)
        m, k = polys.shape
        if m and k < 3:
            raise MeshError(f"{m} polygons with {k} vertices (at least 3 needed)", polygons=np.arange(m))
        if k == 3:
            return polys.copy(), np.arange(m, dtype=np.int64)
        lens = np.full(m, k, dtype=np.int64)
        flat = polys.reshape(-1)
    else:
        polys = _as_polygons(polygons)
        lens = np.array([len(p) for p in polys], dtype=np.int64)
        flat = np.concatenate(polys) if polys else np.zeros(0, dtype=np.int64)
    bad = np.flatnonzero(lens < 3)
    if bad.size:
        raise MeshError(
            f"{bad.size} polygons with fewer than 3 vertices: {list_some(bad)}", polygons=bad
        )
    n_tri = lens - 2
    poly_of_tri = np.repeat(np.arange(len(lens), dtype=np.int64), n_tri)
    starts = np.concatenate(([0], np.cumsum(lens)[:-1])).astype(np.int64)
    tri_starts = np.concatenate(([0], np.cumsum(n_tri)[:-1])).astype(np.int64)
    local = np.arange(len(poly_of_tri), dtype=np.int64) - tri_starts[poly_of_tri] + 1
    base = starts[poly_of_tri]
    triangles = np.stack([flat[base], flat[base + local], flat[base + local + 1]], axis=1)
    return triangles, poly_of_tri


# ---------------------------------------------------------------------------------------------
# Topology
# ---------------------------------------------------------------------------------------------


def _label_components(n, a, b):
    """Connected components of the graph on ``n`` nodes with links ``a[i] -- b[i]``.

    Vectorized union-find (min-label hooking + pointer jumping). Returns labels 0..C-1, numbered
    in order of each component's smallest node, and C.
    """
    parent = np.arange(n, dtype=np.int64)
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    while a.size:
        pa, pb = parent[a], parent[b]
        keep = pa != pb
        if not keep.any():
            break
        a, b, pa, pb = a[keep], b[keep], pa[keep], pb[keep]
        lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
        np.minimum.at(parent, hi, lo)  # parent[i] <= i always: no cycles
        while True:  # full path compression: every node points at its root
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand
    roots, labels = np.unique(parent, return_inverse=True)
    return labels.reshape(-1).astype(np.int64), len(roots)


def _edge_list(pairs, limit=6):
    return list_some([f"({i}, {j})" for i, j in pairs.tolist()], limit)


class Topology:
    """Connectivity of a consistently oriented, edge-manifold triangle mesh.

    ``Topology(triangles, n_vertices)``. Raises :class:`MeshError` for indices out of range
    (``triangles=``), triangles that repeat a vertex (``triangles=``), edges shared by more than
    two triangles (``edges=`` (e, 2) vertex pairs, checked first) and inconsistent orientation,
    i.e. a directed edge used by two triangles (``edges=``). Non-manifold *vertices* (bowties)
    and unreferenced vertices are allowed.

    Attributes (int64 arrays unless noted; "edge e" of triangle t is the edge opposite its local
    vertex e, i.e. ``(faces[t, (e+1)%3], faces[t, (e+2)%3])``, docs/design.md §2):

    - ``faces`` (m, 3), ``n_vertices``, ``n_faces``
    - ``neighbors`` (m, 3): triangle across edge e, -1 on a boundary edge
    - ``opposite`` (m, 3): vertex of that neighbor not on the shared edge, -1 on a boundary edge
    - ``neighbor_slot`` (m, 3): ``e'`` with ``neighbors[neighbors[t, e], e'] == t``, -1 on boundary
    - ``edges`` (E, 2): unique undirected edges, each as (low, high), sorted lexicographically
    - ``face_edges`` (m, 3): index into ``edges`` of edge e of each triangle
    - ``boundary_edges`` (b, 2): boundary edges, directed as in their triangle (so the boundary
      loops run with the mesh orientation), in triangle order
    - ``boundary_vertices``: sorted vertices on a boundary edge
    - ``face_component`` (m,): labels 0..C-1 of components connected through shared edges,
      numbered by their first triangle; ``n_components`` = C
    - ``vertex_component`` (n,): component of a triangle using the vertex (the smallest label if
      a non-manifold vertex joins several), -1 for unreferenced vertices
    - ``referenced`` (n,) bool: vertex used by some triangle
    - ``nonmanifold_vertices``: sorted vertices whose triangles form more than one fan (bowtie);
      ``fans_per_vertex`` (n,) the number of fans (0 for unreferenced vertices)
    """

    def __init__(self, triangles, n_vertices):
        n = int(n_vertices)
        faces = np.asarray(triangles)
        if faces.size == 0:
            faces = faces.reshape(0, 3)
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise MeshError(f"triangles must be an (m, 3) array, got shape {faces.shape}")
        if faces.dtype.kind not in "iu":
            if faces.dtype.kind == "f" and np.all(np.isfinite(faces)) and np.all(faces == np.round(faces)):
                pass
            else:
                raise MeshError(f"triangle indices must be integers, got dtype {faces.dtype}")
        faces = faces.astype(np.int64)
        m = len(faces)
        if n < 0:
            raise MeshError(f"n_vertices must be >= 0, got {n}")
        out = np.flatnonzero(((faces < 0) | (faces >= n)).any(axis=1))
        if out.size:
            raise MeshError(
                f"{out.size} triangles with vertex indices out of range 0..{n - 1}: "
                f"{list_some(out)}",
                triangles=out,
            )
        rep = np.flatnonzero(
            (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])
        )
        if rep.size:
            raise DegenerateError(
                f"{rep.size} triangles repeat a vertex: {list_some(rep)}", triangles=rep
            )

        # Half-edge h = 3 t + e is edge e of triangle t, directed (faces[t,e+1] -> faces[t,e+2]).
        src = faces[:, [1, 2, 0]].reshape(-1)
        dst = faces[:, [2, 0, 1]].reshape(-1)
        lo, hi = np.minimum(src, dst), np.maximum(src, dst)
        key = lo * n + hi
        order = np.argsort(key, kind="stable")
        skey = key[order]
        first = np.ones(len(skey), dtype=bool)
        first[1:] = skey[1:] != skey[:-1]
        edge_start = np.flatnonzero(first)
        counts = np.diff(np.append(edge_start, len(skey)))
        edges = np.stack([lo[order[edge_start]], hi[order[edge_start]]], axis=1).reshape(-1, 2)

        nm = np.flatnonzero(counts > 2)
        if nm.size:
            bad = edges[nm]
            raise NonManifoldError(
                f"{nm.size} non-manifold edges (shared by more than two triangles): "
                f"{_edge_list(bad)}",
                edges=bad,
            )
        # With at most two half-edges per edge, a pair is consistent iff it runs both ways.
        pair = np.flatnonzero(~first)  # sorted positions whose predecessor is the same edge
        h1, h2 = order[pair - 1], order[pair]
        same_dir = src[h1] == src[h2]
        if same_dir.any():
            bad = np.stack([src[h1[same_dir]], dst[h1[same_dir]]], axis=1)
            raise OrientationError(
                f"inconsistent orientation: {len(bad)} edges are used in the same direction by "
                f"both their triangles: {_edge_list(bad)} (flip triangles so that neighbors "
                f"traverse shared edges in opposite directions)",
                edges=bad,
            )

        twin = np.full(3 * m, -1, dtype=np.int64)
        twin[h1], twin[h2] = h2, h1
        edge_of_half = np.empty(3 * m, dtype=np.int64)
        edge_of_half[order] = np.cumsum(first) - 1

        has = twin >= 0
        nb = np.where(has, twin // 3, -1)
        slot = np.where(has, twin % 3, -1)
        opp = np.full(3 * m, -1, dtype=np.int64)
        opp[has] = faces[nb[has], slot[has]]

        self.faces = faces
        self.n_vertices = n
        self.n_faces = m
        self.neighbors = nb.reshape(m, 3)
        self.opposite = opp.reshape(m, 3)
        self.neighbor_slot = slot.reshape(m, 3)
        self.edges = edges
        self.face_edges = edge_of_half.reshape(m, 3)
        bnd = ~has
        self.boundary_edges = np.stack([src[bnd], dst[bnd]], axis=1).reshape(-1, 2)
        self.boundary_vertices = np.unique(self.boundary_edges)

        # Components through shared edges.
        self.face_component, self.n_components = _label_components(m, h1 // 3, h2 // 3)

        referenced = np.zeros(n, dtype=bool)
        referenced[faces.reshape(-1)] = True
        self.referenced = referenced
        vcomp = np.full(n, np.iinfo(np.int64).max, dtype=np.int64)
        np.minimum.at(vcomp, faces.reshape(-1), np.repeat(self.face_component, 3))
        vcomp[~referenced] = -1
        self.vertex_component = vcomp

        # Fans: corners (t, local v) linked across interior edges at v. Across half-edge h = 3t+e
        # (a -> b, a = faces[t,e+1]) and its twin g = 3u+e' (b -> a): corner of a in t is
        # (t, e+1), in u it is (u, e'+2); corner of b: (t, e+2) and (u, e'+1).
        t1, e1 = h1 // 3, h1 % 3
        t2, e2 = h2 // 3, h2 % 3
        ca = np.concatenate([3 * t1 + (e1 + 1) % 3, 3 * t1 + (e1 + 2) % 3])
        cb = np.concatenate([3 * t2 + (e2 + 2) % 3, 3 * t2 + (e2 + 1) % 3])
        corner_label, _ = _label_components(3 * m, ca, cb)
        corner_vertex = faces.reshape(-1)
        fan_key = np.unique(corner_vertex * (3 * m) + corner_label)
        self.fans_per_vertex = np.bincount(fan_key // (3 * m), minlength=n).astype(np.int64)
        self.nonmanifold_vertices = np.flatnonzero(self.fans_per_vertex > 1)

    @property
    def n_edges(self):
        return len(self.edges)

    def __repr__(self):
        return (
            f"Topology({self.n_vertices} vertices, {self.n_faces} triangles, {self.n_edges} edges, "
            f"{len(self.boundary_edges)} boundary edges, {self.n_components} components)"
        )


# ---------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------


def check_geometry(vertices, triangles):
    """Raise :class:`MeshError` for bad geometry; return None on success.

    - non-finite coordinates of vertices used by a triangle (``vertices=``); unreferenced
      vertices may hold anything;
    - degenerate triangles (``triangles=``): area < ``DEGENERATE_AREA_FACTOR`` (1e-12) times the
      squared bounding-box diagonal of the referenced vertices. Scale-free; it catches repeated
      positions and collinear triples, not merely small triangles.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MeshError(f"vertices must be an (n, 3) array, got shape {vertices.shape}")
    tris = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if tris.size and (tris.min() < 0 or tris.max() >= len(vertices)):
        bad = np.flatnonzero(((tris < 0) | (tris >= len(vertices))).any(axis=1))
        raise MeshError(
            f"{bad.size} triangles with vertex indices out of range: {list_some(bad)}", triangles=bad
        )
    used = np.unique(tris)
    finite = np.isfinite(vertices[used]).all(axis=1)
    if not finite.all():
        bad = used[~finite]
        raise MeshError(
            f"{bad.size} vertices with non-finite coordinates: {list_some(bad)}", vertices=bad
        )
    if not len(tris):
        return None
    p = vertices[used]
    diag2 = float(np.sum((p.max(axis=0) - p.min(axis=0)) ** 2))
    x0, x1, x2 = vertices[tris[:, 0]], vertices[tris[:, 1]], vertices[tris[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(x1 - x0, x2 - x0), axis=1)
    bad = np.flatnonzero(~(area >= DEGENERATE_AREA_FACTOR * diag2) | (area == 0))
    if bad.size:
        raise DegenerateError(
            f"{bad.size} degenerate (zero-area) triangles: {list_some(bad)} "
            f"(area below {DEGENERATE_AREA_FACTOR:g} x bounding-box diagonal^2)",
            triangles=bad,
        )
    return None


def _int_indices(values, what):
    arr = np.asarray(values)
    if arr.size == 0:
        return np.zeros(0, dtype=np.int64)
    if arr.ndim != 1:
        arr = arr.reshape(-1) if arr.ndim == 0 else arr
        if arr.ndim != 1:
            raise LandmarkError(f"{what} must be a 1-D list of vertex indices, got shape {arr.shape}")
    if arr.dtype.kind == "b" or arr.dtype.kind not in "iuf":
        raise LandmarkError(f"{what} must be integer vertex indices, got {arr.dtype}")
    if arr.dtype.kind == "f":
        ok = np.isfinite(arr) & (arr == np.round(np.nan_to_num(arr)))
        if not ok.all():
            bad = np.flatnonzero(~ok)
            raise LandmarkError(
                f"{what} must be integer vertex indices; entries {list_some(bad)} are not",
                **{"landmarks" if what == "landmarks" else "fixed": bad},
            )
    return arr.astype(np.int64)


#: How far a surface landmark's barycentric weights may sum from 1 (they are then normalized).
BARYCENTRIC_TOLERANCE = 1e-6


def _point_entries(entries, what="landmark"):
    """Split a list of landmarks (``what="landmark"``) or anchors (``"anchor"``) into vertex
    indices and surface points.

    Returns ``(vertex (k,) int64, face (k,) int64, bary (k, 3) float64, on_vertex (k,) bool)``:
    entry ``i`` is vertex ``vertex[i]`` where ``on_vertex[i]``, else the surface point
    ``(face[i], bary[i])``. A list of plain indices takes the vectorized path of
    :func:`_int_indices`. Errors name entry positions (``landmarks=`` or ``fixed=``).
    """
    kind = "landmarks" if what == "landmark" else "fixed"
    listed = entries if isinstance(entries, (list, tuple)) else None
    if listed is None or (not any(_is_surface_point(e) for e in listed) and _is_rectangular(listed)):
        vertex = _int_indices(entries, kind)
        k = vertex.size
        return vertex, np.zeros(k, np.int64), np.zeros((k, 3)), np.ones(k, bool)
    k = len(listed)
    vertex, face, bary = np.zeros(k, np.int64), np.zeros(k, np.int64), np.zeros((k, 3))
    on_vertex = np.ones(k, bool)
    for i, e in enumerate(listed):
        if _is_surface_point(e):
            f, w = e
            if not isinstance(f, (int, np.integer)) or isinstance(f, (bool, np.bool_)):
                raise LandmarkError(f"{what} #{i}: the face must be an integer index, got {f!r}",
                                    **{kind: [i]})
            try:
                bary[i] = np.asarray(w, dtype=np.float64)
            except (TypeError, ValueError):
                raise LandmarkError(f"{what} #{i} (face {f}): barycentric weights must be "
                                    f"3 numbers, got {w!r}", **{kind: [i]}) from None
            face[i], on_vertex[i] = f, False
        elif isinstance(e, (int, np.integer)) and not isinstance(e, (bool, np.bool_)):
            vertex[i] = e
        else:
            raise LandmarkError(f"{what} #{i} must be a vertex index or (face, (w0, w1, w2)), "
                                f"got {e!r}", **{kind: [i]})
    return vertex, face, bary, on_vertex


def _is_rectangular(entries):
    """True if numpy can make an array of ``entries`` (a ragged list goes entry by entry)."""
    try:
        np.asarray(entries)
    except ValueError:
        return False
    return True


def _is_surface_point(entry):
    """True for ``(face, (w0, w1, w2))``: a pair whose second item is a sequence of three."""
    return (isinstance(entry, (list, tuple)) and len(entry) == 2
            and isinstance(entry[1], (list, tuple, np.ndarray)) and len(entry[1]) == 3)


def check_landmarks(n_vertices, landmarks, targets, fixed=(), weights=None, referenced=None,
                    triangles=None):
    """Validate and normalize landmarks, targets, anchors and weights.

    A landmark is a vertex index or a surface point ``(face, (w0, w1, w2))`` on triangle
    ``triangles[face] = (a, b, c)`` at ``w0 X_a + w1 X_b + w2 X_c`` (w ≥ 0, Σw = 1 within
    ``BARYCENTRIC_TOLERANCE``, then normalized to sum 1 exactly).

    An anchor (an entry of ``fixed``) is a vertex index or a surface point of the same form.

    Returns ``(W (k, n) csr float64, targets (k, 3) float64, fixed (f,) int64 sorted unique,
    weights (k,) float64, A (s, n) csr float64)``: landmark ``i`` sits at ``(W @ X)[i]``; a
    vertex landmark's row is a row of the identity, a surface point's has its three barycentric
    weights (zeros dropped). ``fixed`` are the anchor vertices, ``A`` the rows of the surface
    anchors held at ``A @ X``; a surface anchor on one vertex (weights (1, 0, 0)) is that vertex
    in ``fixed``, one on fixed vertices only holds nothing more and is dropped.
    Landmark order is kept; a vertex listed twice with identical (bitwise equal) target and
    weight is merged into its first occurrence (surface points are never merged). ``weights``
    may be None (all 1), a scalar or a (k,) array.

    Raises :class:`LandmarkError` for: no landmarks (with or without fixed vertices), wrong
    shapes, indices out of range (``landmarks=`` positions in the landmark list, or
    ``vertices=`` for fixed), non-finite targets (``landmarks=`` positions), the same vertex
    with different targets or weights (``vertices=``), negative or non-finite weights
    (``landmarks=`` positions), a vertex that is both fixed and a landmark (``vertices=``), a
    surface point with a face out of range or bad barycentric weights, or on fixed vertices only
    (``landmarks=`` positions; ``fixed=`` positions for a bad surface anchor).

    ``referenced``: optional (n,) bool mask of vertices used by a triangle
    (``Topology.referenced``); a landmark on an unreferenced vertex is then an error
    (``vertices=``). Fixed unreferenced vertices are allowed (they stay put anyway).
    ``triangles`` (m, 3): needed for surface points.
    """
    n = int(n_vertices)
    lm, face, bary, on_vertex = _point_entries(landmarks)
    av, af, ab, a_on = _point_entries(fixed, "anchor")
    fx = av[a_on]
    if lm.size == 0:
        if av.size == 0:
            raise LandmarkError("nothing to solve for: no landmarks and no fixed vertices")
        raise LandmarkError(
            f"no landmarks: {av.size} anchors but no landmark to move", vertices=np.unique(fx)
        )
    k = lm.size

    def named(i):
        return f"#{i} (vertex {lm[i]})" if on_vertex[i] else f"#{i} (face {face[i]})"

    try:
        tg = np.asarray(targets, dtype=np.float64) if not _is_empty(targets) else np.zeros((0, 3))
    except (TypeError, ValueError):
        raise LandmarkError(f"targets must be a ({k}, 3) array of numbers") from None
    if tg.shape == (3,) and k == 1:
        tg = tg.reshape(1, 3)
    if tg.shape != (k, 3):
        raise LandmarkError(f"targets must have shape ({k}, 3) for {k} landmarks, got {tg.shape}")
    if weights is None:
        w = np.ones(k, dtype=np.float64)
    else:
        try:
            w = np.asarray(weights, dtype=np.float64)
        except (TypeError, ValueError):
            raise LandmarkError(f"weights must be a ({k},) array of numbers") from None
        if w.ndim == 0:
            w = np.full(k, float(w))
        if w.shape != (k,):
            raise LandmarkError(f"weights must have shape ({k},) for {k} landmarks, got {w.shape}")

    out = np.flatnonzero(on_vertex & ((lm < 0) | (lm >= n)))
    if out.size:
        raise LandmarkError(
            f"{out.size} landmarks with vertex index out of range 0..{n - 1}: "
            + list_some([named(i) for i in out]),
            landmarks=out,
        )
    n_tris = 0 if triangles is None else len(np.asarray(triangles).reshape(-1, 3))
    if not on_vertex.all():
        _check_surface_points(face, bary, on_vertex, n_tris, named)
    if not a_on.all():
        _check_surface_points(af, ab, a_on, n_tris, lambda i: f"anchor #{i} (face {af[i]})",
                              "anchor", "fixed")
    out = np.flatnonzero((fx < 0) | (fx >= n))
    if out.size:
        raise LandmarkError(
            f"{out.size} fixed vertex indices out of range 0..{n - 1}: {list_some(fx[out])}",
            vertices=fx[out],
        )
    bad = np.flatnonzero(~np.isfinite(tg).all(axis=1))
    if bad.size:
        raise LandmarkError(
            f"{bad.size} landmarks with non-finite targets: "
            + list_some([named(i) for i in bad]),
            landmarks=bad,
        )
    bad = np.flatnonzero(~(np.isfinite(w) & (w >= 0)))
    if bad.size:
        raise LandmarkError(
            f"{bad.size} landmarks with negative or non-finite weights: "
            + list_some([f"{named(i)[:-1]}, weight {w[i]:g})" for i in bad]),
            landmarks=bad,
        )

    # Duplicate vertices: merge identical, reject conflicting.
    at = np.flatnonzero(on_vertex)
    uniq, first, inv = np.unique(lm[at], return_index=True, return_inverse=True)
    first, inv = at[first], inv.reshape(-1)
    if uniq.size < at.size:
        conflict = np.any(tg[at] != tg[first[inv]], axis=1) | (w[at] != w[first[inv]])
        if conflict.any():
            bad = np.unique(lm[at][conflict])
            raise LandmarkError(
                f"{bad.size} vertices given as landmarks more than once with different targets "
                f"or weights: {list_some(bad)}",
                vertices=bad,
            )
        keep = np.sort(np.concatenate([first, np.flatnonzero(~on_vertex)]))
        lm, face, bary, on_vertex, tg, w = (a[keep] for a in (lm, face, bary, on_vertex, tg, w))

    A = _landmark_matrix(n, av, af, ab, a_on, triangles)[np.flatnonzero(~a_on)]
    one = np.diff(A.indptr) == 1                         # (1, 0, 0): that vertex is the anchor
    fx = np.unique(np.concatenate([fx, A.indices[A.indptr[:-1][one]]]))
    held = np.zeros(n, bool)
    held[fx] = True
    free_corners = np.add.reduceat(~held[A.indices], A.indptr[:-1]) if A.nnz else np.zeros(0, int)
    A = A[np.flatnonzero(~one & (free_corners > 0))]
    both = np.intersect1d(lm[on_vertex], fx)
    if both.size:
        if both.size == 1:
            msg = f"vertex {both[0]} is both a landmark and fixed"
        else:
            msg = f"{both.size} vertices are both landmarks and fixed: {list_some(both)}"
        raise LandmarkError(msg, vertices=both)

    if referenced is not None:
        check_referenced(referenced, lm[on_vertex], "landmarks")
    W = _landmark_matrix(n, lm, face, bary, on_vertex, triangles)
    is_fixed = np.zeros(n, bool)
    is_fixed[fx] = True
    pinned = np.flatnonzero(~on_vertex & (np.add.reduceat(~is_fixed[W.indices], W.indptr[:-1]) == 0))
    if pinned.size:
        raise LandmarkError(
            f"{pinned.size} surface landmarks on fixed vertices only (they cannot move): "
            + list_some([f"#{i} (face {face[i]})" for i in pinned]),
            landmarks=pinned,
        )
    return W, tg, fx, w, A


def _check_surface_points(face, bary, on_vertex, m, named, what="landmark", kind="landmarks"):
    """LandmarkError (``kind=`` positions) for the first kind of bad surface point found."""
    surface = ~on_vertex
    total = bary.sum(axis=1)
    for bad, why in (
        (surface & ((face < 0) | (face >= m)), f"face index out of range 0..{m - 1}"),
        (surface & ~np.isfinite(bary).all(axis=1), "non-finite barycentric weights"),
        (surface & (bary < 0).any(axis=1), "negative barycentric weights"),
        (surface & ~(np.abs(total - 1.0) <= BARYCENTRIC_TOLERANCE),
         f"barycentric weights not summing to 1 (within {BARYCENTRIC_TOLERANCE:g})"),
    ):
        bad = np.flatnonzero(bad)
        if bad.size:
            raise LandmarkError(f"{bad.size} surface {what}s with {why}: "
                                + list_some([named(i) for i in bad]), **{kind: bad})


def _landmark_matrix(n, vertex, face, bary, on_vertex, triangles):
    """W (k, n) csr: identity rows for vertex landmarks, normalized barycentric rows for
    surface points (explicit zeros dropped, so a (1, 0, 0) point is exactly its vertex)."""
    k = len(vertex)
    rows = np.repeat(np.arange(k), 3)
    if on_vertex.all():
        cols, vals = np.repeat(vertex, 3), np.tile([1.0, 0.0, 0.0], k)
    else:
        tris = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        corners = np.where(on_vertex[:, None], vertex[:, None], tris[np.where(on_vertex, 0, face)])
        total = np.where(on_vertex, 1.0, bary.sum(axis=1))[:, None]
        weights = np.where(on_vertex[:, None], [1.0, 0.0, 0.0], bary / total)
        cols, vals = corners.ravel(), weights.ravel()
    W = sp.csr_matrix((vals, (rows, cols)), shape=(k, n))
    W.eliminate_zeros()
    return W


def _is_empty(x):
    try:
        return len(x) == 0
    except TypeError:
        return False


def check_referenced(referenced, indices, what="landmarks"):
    """Raise :class:`LandmarkError` (``vertices=``) if some ``indices`` are used by no triangle.

    ``referenced``: a :class:`Topology` or an (n,) bool mask.
    """
    mask = referenced.referenced if isinstance(referenced, Topology) else np.asarray(referenced, bool)
    idx = np.asarray(indices, dtype=np.int64).reshape(-1)
    bad = np.unique(idx[~mask[idx]])
    if bad.size:
        raise LandmarkError(
            f"{bad.size} {what} on vertices that belong to no triangle: {list_some(bad)}",
            vertices=bad,
        )
