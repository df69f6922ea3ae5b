"""Quality metrics for deformation results (numpy/scipy only, vectorized).

Shapes: ``vertices`` / ``rest`` / ``deformed`` (n, 3) float; ``triangles`` (m, 3) int;
``landmarks`` (k,) int; ``targets`` (k, 3) float. "diag" is the bounding-box diagonal
``|max_v x - min_v x|`` of the REST mesh unless a function says otherwise.
"""

import numpy as np

__all__ = [
    "bbox_diagonal", "boundary_vertices", "landmark_error_diag100", "cotangent_laplacian_vectors",
    "vertex_areas", "mean_curvature", "curvature_change", "curvature_change_stats",
    "DH_EDGES", "log_histogram", "triangle_normals",
    "flipped_or_collapsed", "self_intersections", "volume", "relative_volume_change",
    "rms_to_ground_truth_percent_diag", "area_ratio_stats", "is_closed",
]


def bbox_diagonal(vertices):
    """Length of the axis-aligned bounding-box diagonal of ``vertices`` (n, 3) -> float."""
    v = np.asarray(vertices, dtype=np.float64)
    return float(np.linalg.norm(v.max(0) - v.min(0)))


def _edges(triangles):
    """Undirected edges (unique, sorted pairs) and how many triangles use each."""
    t = np.asarray(triangles, dtype=np.int64)
    e = np.sort(np.concatenate([t[:, [1, 2]], t[:, [2, 0]], t[:, [0, 1]]]), axis=1)
    uniq, inv, counts = np.unique(e, axis=0, return_inverse=True, return_counts=True)
    return uniq, inv.reshape(-1), counts


def boundary_vertices(triangles, n_vertices):
    """(n,) bool: vertex lies on a boundary edge (an edge used by exactly one triangle)."""
    uniq, _, counts = _edges(triangles)
    mask = np.zeros(n_vertices, dtype=bool)
    mask[uniq[counts == 1].ravel()] = True
    return mask


def is_closed(triangles):
    """True if every edge is shared by exactly two triangles (closed 2-manifold)."""
    _, _, counts = _edges(triangles)
    return bool(np.all(counts == 2))


def landmark_points(vertices, landmarks):
    """Positions (k, 3) of the landmarks on ``vertices`` (n, 3): ``landmarks`` is (k,) vertex
    indices, or a sparse (k, n) matrix of vertex weights (surface points)."""
    x = np.asarray(vertices, dtype=np.float64)
    if hasattr(landmarks, "tocsr"):
        return np.asarray(landmarks @ x)
    return x[np.asarray(landmarks, dtype=np.int64).reshape(-1)]


def landmark_error_diag100(vertices, landmarks, targets, rest_vertices):
    """Landmark error in units where the REST mesh's bounding-box diagonal is 100 (Table 1).

    ``d_l = 100 * |p_l(x) - targets[l]| / diag(rest_vertices)``, l = 1..k, with ``p_l`` the
    landmark's point (:func:`landmark_points`). Returns ``(max_l d_l, sqrt(mean_l d_l^2))`` as
    floats; (0.0, 0.0) for k = 0.
    """
    points = landmark_points(vertices, landmarks)
    if len(points) == 0:
        return 0.0, 0.0
    d = np.linalg.norm(points - np.asarray(targets, dtype=np.float64).reshape(-1, 3), axis=1)
    d *= 100.0 / bbox_diagonal(rest_vertices)
    return float(d.max()), float(np.sqrt(np.mean(d * d)))


def _corner_cotangents(P):
    """Cotangent of each corner angle: P (m, 3, 3) triangle corners -> (m, 3), corner c's angle
    is at vertex c (between the edges to the two other corners). Degenerate -> 0."""
    a, b, c = P[:, 0], P[:, 1], P[:, 2]
    out = np.empty(P.shape[:2])
    for k, (o, u, w) in enumerate(((a, b, c), (b, c, a), (c, a, b))):
        e1, e2 = u - o, w - o
        cr = np.linalg.norm(np.cross(e1, e2), axis=1)
        dot = np.einsum("ij,ij->i", e1, e2)
        out[:, k] = np.divide(dot, cr, out=np.zeros_like(dot), where=cr > 0)
    return out


def cotangent_laplacian_vectors(vertices, triangles):
    """``L x`` with cotangent weights: (n, 3),
    ``(Lx)_i = sum_{j ~ i} (cot a_ij + cot b_ij) (x_j - x_i)``, a_ij, b_ij the angles opposite
    edge ij in its (one or two) triangles. Not divided by any mass.
    """
    x = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    P = x[t]
    cot = _corner_cotangents(P)
    out = np.zeros_like(x)
    # edge opposite corner c joins corners c+1, c+2 with weight cot_c
    for c in range(3):
        i, j = t[:, (c + 1) % 3], t[:, (c + 2) % 3]
        w = cot[:, c:c + 1] * (x[j] - x[i])
        np.add.at(out, i, w)
        np.add.at(out, j, -w)
    return out


def vertex_areas(vertices, triangles, kind="voronoi"):
    """Per-vertex area (n,). ``"voronoi"``: mixed Voronoi area of Meyer et al. 2003 (Voronoi
    region inside non-obtuse triangles; for an obtuse triangle, area/2 to the obtuse corner and
    area/4 to the others). ``"barycentric"``: one third of each incident triangle's area.
    Both sum to the total surface area."""
    x = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    P = x[t]
    area = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
    if kind == "barycentric":
        A = np.repeat(area[:, None] / 3.0, 3, axis=1)
    elif kind == "voronoi":
        cot = _corner_cotangents(P)
        # squared length of the edge opposite corner c
        l2 = np.stack([np.sum((P[:, (c + 2) % 3] - P[:, (c + 1) % 3]) ** 2, axis=1)
                       for c in range(3)], axis=1)
        # Voronoi part at corner c: (|e_{c,c+1}|^2 cot_{c+2} + |e_{c,c+2}|^2 cot_{c+1}) / 8
        A = np.stack([(l2[:, (c + 2) % 3] * cot[:, (c + 2) % 3]
                       + l2[:, (c + 1) % 3] * cot[:, (c + 1) % 3]) / 8.0 for c in range(3)], axis=1)
        obtuse = cot < 0                                  # angle > 90 degrees
        any_obt = obtuse.any(axis=1)
        A[any_obt] = np.where(obtuse[any_obt], area[any_obt, None] / 2.0, area[any_obt, None] / 4.0)
    else:
        raise ValueError(f"unknown area kind {kind!r}")
    out = np.zeros(len(x))
    np.add.at(out, t.ravel(), A.ravel())
    return out


def triangle_normals(vertices, triangles, unit=True):
    """Face normals (m, 3) ``(x_j - x_i) x (x_k - x_i)``; unit length if ``unit`` (0 for
    degenerate triangles)."""
    x = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    N = np.cross(x[t[:, 1]] - x[t[:, 0]], x[t[:, 2]] - x[t[:, 0]])
    if unit:
        ln = np.linalg.norm(N, axis=1, keepdims=True)
        N = np.divide(N, ln, out=np.zeros_like(N), where=ln > 0)
    return N


def mean_curvature(vertices, triangles, length_scale=None, area="voronoi", signed=True):
    """Discrete mean curvature per vertex (n,), in units of 1/length_scale.

    ``Δx_i = (Lx)_i / (2 A_i)`` (cotangent Laplace–Beltrami, ``A_i`` the mixed Voronoi or
    barycentric vertex area, see :func:`vertex_areas`); on a smooth surface ``Δx = -2 H n``, so
    ``|H_i| = |Δx_i| / 2``. With ``signed``, H takes the sign of ``-Δx_i · n_i`` (``n_i`` the
    area-weighted vertex normal): positive on a sphere with outward normals.
    The result is multiplied by ``length_scale`` so it is the curvature of the mesh scaled by
    ``1/length_scale``; default ``length_scale`` = this mesh's bounding-box diagonal (unit
    diagonal); pass 1.0 for world units. Values on boundary vertices are not meaningful;
    vertices without incident area get 0.
    """
    x = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    if length_scale is None:
        length_scale = bbox_diagonal(x)
    lap = cotangent_laplacian_vectors(x, t)
    A = vertex_areas(x, t, area)
    delta = np.divide(lap, 2.0 * A[:, None], out=np.zeros_like(lap), where=A[:, None] > 0)
    H = 0.5 * np.linalg.norm(delta, axis=1)
    if signed:
        Nf = triangle_normals(x, t, unit=False)
        nv = np.zeros_like(x)
        for c in range(3):
            np.add.at(nv, t[:, c], Nf)
        H = np.where(np.einsum("ij,ij->i", delta, nv) > 0, -H, H)
    return H * float(length_scale)


def curvature_change(rest, deformed, triangles, area="voronoi"):
    """Per-vertex change of discrete mean curvature (docs/design.md §11 "dH"), (q,) float over the q
    INTERIOR vertices (not on a boundary edge, with positive area in both meshes).

    Both meshes are scaled by the REST mesh's bounding-box diagonal (so a rest mesh with unit
    diagonal is the reference for both; a uniform 1.5x growth gives ``dH = |H_rest| / 3``):
    ``dH_i = |H_def,i - H_rest,i|`` with signed H from :func:`mean_curvature`
    (``length_scale = diag(rest)``).
    """
    rest = np.asarray(rest, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    s = bbox_diagonal(rest)
    Hr = mean_curvature(rest, t, s, area)
    Hd = mean_curvature(deformed, t, s, area)
    ok = ~boundary_vertices(t, len(rest))
    ok &= (vertex_areas(rest, t, "barycentric") > 0) & (vertex_areas(deformed, t, "barycentric") > 0)
    return np.abs(Hd - Hr)[ok]


def curvature_change_stats(rest, deformed, triangles, area="voronoi"):
    """Statistics of :func:`curvature_change`: dict ``mean, std, p99, max, n`` (floats, n int)."""
    d = curvature_change(rest, deformed, triangles, area)
    if d.size == 0:
        return {"mean": 0.0, "std": 0.0, "p99": 0.0, "max": 0.0, "n": 0}
    return {"mean": float(d.mean()), "std": float(d.std()), "p99": float(np.percentile(d, 99)),
            "max": float(d.max()), "n": int(d.size)}


#: Fixed histogram bins for dH (log-spaced, 10 per decade over [1e-3, 1e3]), shared by every
#: case and method so histograms from different runs can be compared and overlaid.
DH_EDGES = np.logspace(-3, 3, 61)


def log_histogram(values, edges=DH_EDGES):
    """Histogram of positive ``values`` (q,) on ``edges`` (b + 1,): dict ``edges`` (b + 1),
    ``counts`` (b,) int, ``below`` / ``above``: how many values fall outside the edges."""
    v = np.asarray(values, dtype=np.float64)
    counts, _ = np.histogram(v, bins=edges)
    return {"edges": edges.tolist(), "counts": counts.tolist(), "below": int((v < edges[0]).sum()),
            "above": int((v > edges[-1]).sum())}


def _edge_neighbor_normal_sum(Nu, triangles):
    """For each triangle, the sum of the unit normals ``Nu`` of the triangles sharing an edge."""
    m = len(triangles)
    _, inv, _ = _edges(triangles)
    tri_of = np.tile(np.arange(m), 3)
    order = np.argsort(inv, kind="stable")
    e_sorted, t_sorted = inv[order], tri_of[order]
    same = e_sorted[1:] == e_sorted[:-1]           # consecutive half-edges of one edge
    a, b = t_sorted[:-1][same], t_sorted[1:][same]  # (non-manifold edges give chains: fine)
    S = np.zeros((m, 3))
    np.add.at(S, a, Nu[b])
    np.add.at(S, b, Nu[a])
    return S


def flipped_or_collapsed(rest, deformed, triangles, collapse_tol=1e-8):
    """Count broken triangles of a deformed mesh. Definitions (rotation-invariant, so valid for
    the large global rotations of the Botsch–Sorkine cases):

    - collapsed: deformed area < ``collapse_tol`` * mean deformed area (or zero);
    - folded (in a mesh): the unit normal ``n_t`` makes more than 90° with the sum of the unit
      normals of its edge-neighbors, ``n_t · Σ_u n_u < 0`` (a local fold-over / flipped
      triangle; dihedral angles up to 90° — e.g. a cube's edges — are not folds);
    - new fold: folded in ``deformed`` but not in ``rest`` (sharp features of the input are
      not blamed on the solver).

    Returns dict ``count`` (= |collapsed ∪ new folds|, the headline number), ``collapsed``,
    ``folded`` (in deformed), ``folded_rest``, and ``flipped_vs_rest`` (``n_def · n_rest < 0``;
    only meaningful for deformations without large rotations, e.g. squarespike / plane).
    """
    t = np.asarray(triangles, dtype=np.int64)
    Nr, Nd = triangle_normals(rest, t, False), triangle_normals(deformed, t, False)
    area_d = 0.5 * np.linalg.norm(Nd, axis=1)
    collapsed = area_d <= collapse_tol * max(area_d.mean(), 0.0)
    folds = []
    for N in (Nr, Nd):
        ln = np.linalg.norm(N, axis=1, keepdims=True)
        Nu = np.divide(N, ln, out=np.zeros_like(N), where=ln > 0)
        S = _edge_neighbor_normal_sum(Nu, t)
        folds.append(np.einsum("ij,ij->i", Nu, S) < 0)
    folded_rest, folded = folds
    flipped_vs_rest = np.einsum("ij,ij->i", Nr, Nd) < 0
    bad = collapsed | (folded & ~folded_rest)
    return {"count": int(bad.sum()), "collapsed": int(collapsed.sum()), "folded": int(folded.sum()),
            "folded_rest": int(folded_rest.sum()), "flipped_vs_rest": int(flipped_vs_rest.sum())}


# -------------------------------------------------------------------------------------------
# Self-intersections
# -------------------------------------------------------------------------------------------

def _candidate_pairs(lo, hi, max_cells_factor=16):
    """Triangle pairs whose AABBs share a uniform-grid cell (unique, i < j).

    Cell size: the median AABB extent (doubled until the total number of (triangle, cell)
    entries is at most ``max_cells_factor * m``)."""
    m = len(lo)
    origin = lo.min(0)
    ext = np.max(hi - lo, axis=1)
    h = float(np.median(ext)) if m else 1.0
    if not h > 0:
        h = float(np.max(hi.max(0) - origin)) / max(m, 1) ** (1 / 3) or 1.0
    while True:
        clo = np.floor((lo - origin) / h).astype(np.int64)
        chi = np.floor((hi - origin) / h).astype(np.int64)
        dims = chi - clo + 1
        count = dims.prod(axis=1)
        if count.sum() <= max_cells_factor * m or h > 1e6 * np.max(ext):
            break
        h *= 2.0
    gdim = chi.max(0) + 1
    tri = np.repeat(np.arange(m), count)
    start = np.repeat(np.cumsum(count) - count, count)
    k = np.arange(len(tri)) - start                   # local cell index within the AABB
    d = dims[tri]
    cx = clo[tri, 0] + k % d[:, 0]
    cy = clo[tri, 1] + (k // d[:, 0]) % d[:, 1]
    cz = clo[tri, 2] + k // (d[:, 0] * d[:, 1])
    key = cx + gdim[0] * (cy + gdim[1] * cz)
    order = np.argsort(key, kind="stable")
    key, tri = key[order], tri[order]
    # groups of equal key; for each entry p, pair with the later entries of its group
    brk = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    gsize = np.diff(np.r_[brk, len(key)])
    gend = np.repeat(brk + gsize, gsize)
    npair = gend - np.arange(len(key)) - 1
    total = int(npair.sum())
    if total == 0:
        return np.zeros((0, 2), dtype=np.int64)
    p = np.repeat(np.arange(len(key)), npair)
    q = p + 1 + (np.arange(total) - np.repeat(np.cumsum(npair) - npair, npair))
    a, b = tri[p], tri[q]
    pairs = np.unique(np.sort(np.stack([a, b], 1), axis=1) @ np.array([m, 1]))
    return np.stack([pairs // m, pairs % m], 1)


def _orient(a, b, c, d):
    """Signed volume ``(b - a) · ((c - a) x (d - a))`` for stacked points (N, 3) -> (N,)."""
    return np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a))


def _segments_hit_triangles(p, q, a, b, c):
    """Segment pq crosses triangle abc (proper crossing; coplanar configurations -> False)."""
    s1, s2 = _orient(a, b, c, p), _orient(a, b, c, q)
    cross = (s1 * s2 < 0)
    t1, t2, t3 = _orient(p, q, a, b), _orient(p, q, b, c), _orient(p, q, c, a)
    same = ((t1 > 0) & (t2 > 0) & (t3 > 0)) | ((t1 < 0) & (t2 < 0) & (t3 < 0))
    return cross & same


def self_intersections(vertices, triangles, return_pairs=False, chunk=200_000):
    """Number of intersecting pairs of triangles that share no vertex (each pair counted once).

    Broad phase: uniform grid over triangle AABBs (:func:`_candidate_pairs`), then AABB overlap
    and the no-shared-vertex filter. Narrow phase (exact for non-coplanar pairs): two triangles
    sharing no vertex intersect iff an edge of one crosses the other, tested with signed-volume
    predicates on all 6 edge/triangle combinations. Coplanar overlaps are not counted.
    Returns an int, or ``(int, pairs (p, 2))`` with ``return_pairs``.
    """
    x = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    if len(t) < 2:
        return (0, np.zeros((0, 2), np.int64)) if return_pairs else 0
    x = x - 0.5 * (x.min(0) + x.max(0))              # center for better floating-point accuracy
    P = x[t]
    lo, hi = P.min(1), P.max(1)
    cand = _candidate_pairs(lo, hi)
    found = []
    for s in range(0, len(cand), chunk):
        i, j = cand[s:s + chunk, 0], cand[s:s + chunk, 1]
        keep = np.all((lo[i] <= hi[j]) & (lo[j] <= hi[i]), axis=1)
        ti, tj = t[i], t[j]
        shared = (ti[:, :, None] == tj[:, None, :]).any(axis=(1, 2))
        keep &= ~shared
        i, j = i[keep], j[keep]
        A, B = P[i], P[j]
        hit = np.zeros(len(i), dtype=bool)
        for S, T in ((A, B), (B, A)):
            for e in range(3):
                hit |= _segments_hit_triangles(S[:, e], S[:, (e + 1) % 3], T[:, 0], T[:, 1], T[:, 2])
        found.append(np.stack([i[hit], j[hit]], 1))
    pairs = np.concatenate(found) if found else np.zeros((0, 2), np.int64)
    return (len(pairs), pairs) if return_pairs else len(pairs)


# -------------------------------------------------------------------------------------------
# Volume, ground truth, areas
# -------------------------------------------------------------------------------------------

def volume(vertices, triangles):
    """Signed enclosed volume by the divergence theorem,
    ``V = (1/6) Σ_t x_i · (x_j × x_k)``; positive for a closed mesh with outward normals.
    (For open meshes the value depends on the origin and is not meaningful.)"""
    x = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    return float(np.einsum("ij,ij->i", x[t[:, 0]], np.cross(x[t[:, 1]], x[t[:, 2]])).sum() / 6.0)


def boundary_caps(triangles):
    """Triangles (c, 3) that close every hole: for each boundary edge a -> b (an edge of one
    triangle only) the cap (centre, b, a), centre = a new vertex per boundary loop, numbered
    from ``triangles.max() + 1`` in loop order. Returns (caps, loops): loops a list of vertex
    index arrays, each in the order of its directed boundary edges."""
    t = np.asarray(triangles, dtype=np.int64)
    e = np.concatenate([t[:, [1, 2]], t[:, [2, 0]], t[:, [0, 1]]])   # in the order of _edges
    _, inv, counts = _edges(t)
    boundary = e[counts[inv] == 1]
    n = int(t.max()) + 1
    outgoing = {}
    for a, b in boundary:
        outgoing.setdefault(int(a), []).append(int(b))
    loops, caps = [], []
    for start in list(outgoing):
        while outgoing.get(start):
            loop, v = [start], outgoing[start].pop()
            while v != start:          # each boundary edge is used once, so every walk closes
                loop.append(v)
                v = outgoing[v].pop()
            centre = n + len(loops)
            caps += [(centre, loop[(i + 1) % len(loop)], loop[i]) for i in range(len(loop))]
            loops.append(np.array(loop))
    return np.array(caps, dtype=np.int64).reshape(-1, 3), loops


def capped_volume(vertices, triangles, caps=None):
    """:func:`volume` of the mesh with each hole closed by a fan from its boundary loop's
    centroid (:func:`boundary_caps`, or ``caps``: its result for these triangles); the plain
    volume for a closed mesh."""
    x = np.asarray(vertices, dtype=np.float64)
    caps, loops = boundary_caps(triangles) if caps is None else caps
    if not loops:
        return volume(x, triangles)
    centres = np.array([x[loop].mean(axis=0) for loop in loops])
    full = np.vstack([x[:int(np.max(triangles)) + 1], centres])
    return volume(full, np.vstack([triangles, caps]))


def encloses_volume(vertices, triangles, fraction=1e-2):
    """Whether the mesh encloses a volume worth comparing: closed, or capped at least
    ``fraction`` of its bounding-box diagonal cubed (a sheet, flat or bumpy, encloses next to
    none, and its change is noise)."""
    return is_closed(triangles) or \
        abs(capped_volume(vertices, triangles)) >= fraction * bbox_diagonal(vertices) ** 3


def relative_volume_change(rest, deformed, triangles):
    """``capped_volume(deformed) / capped_volume(rest) - 1`` (1.5x growth gives 2.375)."""
    return capped_volume(deformed, triangles) / capped_volume(rest, triangles) - 1.0


def rms_to_ground_truth_percent_diag(vertices, ground_truth, rest_vertices):
    """``100 * sqrt(mean_i |x_i - g_i|^2) / diag(rest_vertices)``: RMS vertex distance to the
    exact answer in percent of the REST bounding-box diagonal (docs/design.md §11, §12)."""
    d2 = np.sum((np.asarray(vertices, float) - np.asarray(ground_truth, float)) ** 2, axis=1)
    return float(100.0 * np.sqrt(d2.mean()) / bbox_diagonal(rest_vertices))


def double_areas(rest, deformed, triangles):
    """Twice the area of each triangle (m,) at rest and deformed."""
    return (np.linalg.norm(triangle_normals(rest, triangles, False), axis=1),
            np.linalg.norm(triangle_normals(deformed, triangles, False), axis=1))


def area_ratio_stats(rest, deformed, triangles):
    """Per-triangle area ratio ``area_def / area_rest`` (m,): dict ``min, max, mean, std``
    (rest-degenerate triangles skipped). 1.5x growth gives 2.25 everywhere."""
    ar, ad = double_areas(rest, deformed, triangles)
    ok = ar > 0
    r = ad[ok] / ar[ok]
    return {"min": float(r.min()), "max": float(r.max()), "mean": float(r.mean()),
            "std": float(r.std()), "median": float(np.median(r)),
            "changed_surface": float(np.mean(np.abs(r - 1.0) > CHANGED))}


CHANGED = 0.05   # a face whose area changed by more than this fraction counts as changed surface


def far_area_ratio(rest, deformed, triangles, landmarks, targets, fraction=1 / 3):
    """Median area ratio (and face count) of the faces whose rest centroid is farther than
    ``fraction`` of the bounding-box diagonal from every moved landmark: 1 when a local edit
    kept the rest of the shape."""
    points = landmark_points(rest, landmarks)
    moved = np.linalg.norm(targets - points, axis=1) > 1e-9 * bbox_diagonal(rest)
    centroids = rest[triangles].mean(axis=1)
    d = np.min(np.linalg.norm(centroids[:, None] - points[moved][None], axis=2), axis=1)
    far = d > fraction * bbox_diagonal(rest)
    ar, ad = double_areas(rest, deformed, triangles)
    far &= ar > 0
    return {"median": float(np.median(ad[far] / ar[far])) if far.any() else None,
            "faces": int(far.sum())}


def region_area_ratio(rest, deformed, triangles, vertices):
    """Area change of the region spanned by ``vertices`` (its faces: all three corners in it):
    dict ``mean`` (mean per-face area ratio), ``total`` (deformed over rest area of the region)
    and ``faces``. A limb lengthened 1.5x without widening gives 1.5 for both."""
    inside = np.zeros(len(rest), bool)
    inside[vertices] = True
    faces = triangles[inside[triangles].all(axis=1)]
    ar, ad = double_areas(rest, deformed, faces)
    ok = ar > 0
    if not ok.any():
        return {"mean": None, "total": None, "faces": 0}
    return {"mean": float(np.mean(ad[ok] / ar[ok])), "total": float(ad[ok].sum() / ar[ok].sum()),
            "faces": int(ok.sum())}


def loose_part_drift(rest, deformed, triangles):
    """Per loose part (every connected part but the largest): the change of its mean distance
    to the largest part's vertices, in % of the rest diagonal (0: it kept its place on the
    surface, e.g. an eye in its socket)."""
    from scipy.spatial import cKDTree

    from plastic_deform.solver.mesh import Topology

    comp = Topology(triangles, len(rest)).vertex_component
    labels = np.bincount(comp[comp >= 0])
    if len(labels) < 2:
        return []
    main = np.flatnonzero(comp == labels.argmax())
    drift = []
    for c in range(len(labels)):
        if c == labels.argmax():
            continue
        part = np.flatnonzero(comp == c)
        before = cKDTree(rest[main]).query(rest[part])[0].mean()
        after = cKDTree(deformed[main]).query(deformed[part])[0].mean()
        drift.append(float(100 * abs(after - before) / bbox_diagonal(rest)))
    return drift
