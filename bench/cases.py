"""Named benchmark cases: mesh + landmarks + anchors + settings (+ ground truth, paper row).

    from bench.cases import get_case, CASES, QUICK
    case = get_case("bunny_grow")
    case.vertices (n, 3) float64, case.triangles (m, 3) int64, case.landmarks (k,) int64,
    case.targets (k, 3) float64, case.fixed (f,) int64, case.settings dict,
    case.ground_truth (n, 3) or None, case.paper_row dict or None

Every case is deterministic (no randomness; vertex picks are made by geometry rules, see each
builder). Meshes are read from ``$PLASTIC_DEFORM_MESHES`` or, by default, from the repository's
``data/meshes`` (sources and licences in its ``SOURCES.md``).

Landmark counting: the paper's Table 1 counts anchored vertices as landmarks too (cylinder 482 =
241 fixed + 241 handle vertices of the Botsch–Sorkine selection). Here anchors are ``fixed`` (hard
constraints, docs/design.md §6) and ``landmarks`` are only the moved vertices, so ``n_landmarks`` is
smaller than the paper's ``#land``; ``paper_row`` keeps the paper's numbers verbatim.
"""

import functools
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO_MESHES = Path(__file__).resolve().parents[1] / "data" / "meshes"

__all__ = ["Case", "CASES", "QUICK", "get_case", "mesh_dir", "read_sel", "read_def", "load_mesh",
           "PAPER_TABLE1", "icosphere", "grid_plate", "open_tube"]


@dataclass
class Case:
    name: str
    vertices: np.ndarray          # (n, 3) float64 rest positions
    triangles: np.ndarray         # (m, 3) int64, consistently oriented
    landmarks: np.ndarray         # (k,) int64 vertex indices
    targets: np.ndarray           # (k, 3) float64 target positions
    fixed: np.ndarray             # (f,) int64 anchored vertex indices (held at rest)
    settings: dict = field(default_factory=dict)   # keyword arguments for solver Settings
    ground_truth: np.ndarray = None                # (n, 3) exact answer, or None
    paper_row: dict = None                         # Table 1 row of the paper, or None
    description: str = ""                          # how the case is set up (for reports)
    points: list = None       # surface landmarks [(face, (w0, w1, w2))], one per target, or None
    #                           (then ``landmarks`` holds each point's heaviest corner)
    regions: dict = None      # named vertex sets {name: (r,) int64} whose area change is reported

    @property
    def landmark_spec(self):
        """What the metrics take: the vertex indices, or for surface landmarks the sparse (k, n)
        matrix of their vertex weights."""
        if self.points is None:
            return self.landmarks
        import scipy.sparse as sp

        rows = np.repeat(np.arange(len(self.points)), 3)
        cols = np.concatenate([self.triangles[f] for f, _ in self.points])
        vals = np.concatenate([np.asarray(w, float) for _, w in self.points])
        return sp.csr_matrix((vals, (rows, cols)), shape=(len(self.points), self.n_vertices))

    @property
    def n_vertices(self):
        return len(self.vertices)

    @property
    def n_triangles(self):
        return len(self.triangles)


# -------------------------------------------------------------------------------------------
# Paper Table 1 (Wen, Wang, Barbič): verbatim. landmark_error is on bounding-box diagonal 100.
# -------------------------------------------------------------------------------------------

def _row(name, v, t, land, iters, eps, spi):
    return {"name": name, "n_vertices": v, "n_triangles": t, "n_landmarks": land,
            "iterations": iters, "landmark_error": eps, "seconds_per_iteration": spi}


PAPER_TABLE1 = {
    "squarespike": _row("squarespike", 441, 800, 84, 13, 0.35, 0.7),
    "sphere": _row("sphere", 642, 1280, 6, 5, 0.57, 0.6),
    "beetle": _row("beetle", 941, 1678, 56, 10, 0.25, 1.8),
    "arch": _row("arch", 1756, 3508, 200, 13, 0.22, 3.6),
    "bunny": _row("bunny", 2503, 4968, 9, 5, 0.23, 4.1),
    "cylinder": _row("cylinder", 4802, 9600, 482, 20, 0.01, 11.6),
    "cactus": _row("cactus", 5261, 10518, 864, 14, 0.05, 15.5),
    "twist bar": _row("twist bar", 6084, 12106, 962, 15, 0.15, 20.7),
    "gingerman": _row("gingerman", 10139, 19800, 5, 12, 0.15, 10.8),
}


# -------------------------------------------------------------------------------------------
# File input
# -------------------------------------------------------------------------------------------

def mesh_dir():
    """Folder of the meshes: ``$PLASTIC_DEFORM_MESHES`` or the repository's ``data/meshes``."""
    env = os.environ.get("PLASTIC_DEFORM_MESHES")
    return Path(env) if env else REPO_MESHES


def _read_off_fallback(path):
    """Tiny OFF reader (triangles and polygons), used only if ``plastic_deform.solver.mesh`` is
    not importable."""
    tokens = []
    with open(path, "r", encoding="latin-1") as f:
        for line in f:
            line = line.split("#", 1)[0].strip()
            if line:
                tokens.extend(line.split())
    if not tokens[0].endswith("OFF"):
        raise ValueError(f"{path}: not an OFF file")
    pos = 1
    n, m = int(tokens[pos]), int(tokens[pos + 1])
    pos += 3
    verts = np.array(tokens[pos:pos + 3 * n], dtype=np.float64).reshape(n, 3)
    pos += 3 * n
    tris = []
    for _ in range(m):
        k = int(tokens[pos])
        poly = [int(x) for x in tokens[pos + 1:pos + 1 + k]]
        pos += 1 + k
        tris.extend((poly[0], poly[i], poly[i + 1]) for i in range(1, k - 1))
    return verts, np.array(tris, dtype=np.int64).reshape(-1, 3)


@functools.lru_cache(maxsize=16)
def _load_mesh_cached(path):
    try:
        from plastic_deform.solver.mesh import read_mesh, triangulate
    except Exception:       # solver not importable: fall back to the tiny OFF reader
        read_mesh = None
    if read_mesh is not None:
        verts, polys = read_mesh(path)
        tris, _ = triangulate(polys)
    else:
        verts, tris = _read_off_fallback(path)
    verts = np.asarray(verts, dtype=np.float64)
    tris = np.asarray(tris, dtype=np.int64)
    verts.setflags(write=False)
    tris.setflags(write=False)
    return verts, tris


def load_mesh(relpath):
    """``(vertices (n,3) float64, triangles (m,3) int64)`` of a mesh under :func:`mesh_dir` (fresh copies)."""
    v, t = _load_mesh_cached(str(mesh_dir() / relpath))
    return v.copy(), t.copy()


def _data_lines(path):
    """Non-empty lines of a text file with ``#`` comments removed."""
    out = []
    with open(path, "r", encoding="latin-1") as f:
        for line in f:
            line = line.split("#", 1)[0].strip()
            if line:
                out.append(line)
    return out


def read_sel(path, n_vertices=None):
    """Botsch–Sorkine ``.sel``: one status per vertex (0 fixed, 1 free, 2 handle), ``#`` comments.

    Returns an (n,) int64 array. Raises ValueError for unknown status values or a count that
    differs from ``n_vertices`` (when given).
    """
    tokens = " ".join(_data_lines(path)).split()
    status = np.array([int(float(t)) for t in tokens], dtype=np.int64)
    if n_vertices is not None and len(status) != n_vertices:
        raise ValueError(f"{path}: {len(status)} status values for {n_vertices} vertices")
    bad = np.flatnonzero((status < 0) | (status > 2))
    if bad.size:
        raise ValueError(f"{path}: status values other than 0/1/2 at lines {bad[:8].tolist()}")
    return status


def read_def(path):
    """Botsch–Sorkine ``.def``: a 4x4 homogeneous handle transform (row-major), ``#`` comments."""
    tokens = " ".join(_data_lines(path)).split()
    if len(tokens) != 16:
        raise ValueError(f"{path}: expected 16 numbers for a 4x4 matrix, got {len(tokens)}")
    T = np.array(tokens, dtype=np.float64).reshape(4, 4)
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValueError(f"{path}: last row of the handle transform is {T[3]}, not [0 0 0 1]")
    return T


def _apply_h(T, X):
    """Apply a 4x4 homogeneous transform to points X (k, 3)."""
    Xh = np.c_[X, np.ones(len(X))] @ T.T
    return Xh[:, :3] / Xh[:, 3:4]


# -------------------------------------------------------------------------------------------
# Generated meshes
# -------------------------------------------------------------------------------------------

def _signed_volume(V, F):
    return float(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0)


def icosphere(subdivisions=3, radius=1.0):
    """Icosahedron subdivided ``subdivisions`` times (4-to-1, midpoints projected to the sphere).

    10 * 4**s + 2 vertices, 20 * 4**s triangles (s = 3: 642 / 1280), outward orientation. The
    icosahedron is the standard one with vertices (0, ±1, ±φ) and cyclic permutations, so the six
    points (±r, 0, 0), (0, ±r, 0), (0, 0, ±r) are vertices (edge midpoints) for s >= 1.
    """
    p = (1.0 + 5.0 ** 0.5) / 2.0
    V = np.array([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0],
                  [0, -1, p], [0, 1, p], [0, -1, -p], [0, 1, -p],
                  [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]], dtype=np.float64)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
                  [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
                  [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                  [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(subdivisions):
        E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
        uniq, inv = np.unique(np.sort(E, axis=1), axis=0, return_inverse=True)
        mid = V[uniq[:, 0]] + V[uniq[:, 1]]
        V = np.vstack([V, mid / np.linalg.norm(mid, axis=1, keepdims=True)])
        m = len(F)
        ab, bc, ca = (len(V) - len(uniq) + inv.reshape(-1)).reshape(3, m)
        a, b, c = F.T
        F = np.concatenate([np.stack([a, ab, ca], 1), np.stack([b, bc, ab], 1),
                            np.stack([c, ca, bc], 1), np.stack([ab, bc, ca], 1)])
    if _signed_volume(V, F) < 0:
        F = F[:, [0, 2, 1]]
    return V * radius, F


def grid_plate(n=21):
    """Flat n x n vertex grid on [0,1]^2 (z = 0): vertex (i, j) at (i/(n-1), j/(n-1)) has index
    j*n + i. Quads are split on alternating diagonals ("union jack": quad (i, j) uses the
    (i,j)-(i+1,j+1) diagonal when i+j is even, else the other), so the pattern is symmetric about
    the center and, for odd n, the center vertex has valence 8. Counter-clockwise (normal +z).
    n = 21: 441 vertices, 800 triangles.
    """
    g = np.arange(n)
    I, J = np.meshgrid(g, g, indexing="xy")
    V = np.c_[I.ravel() / (n - 1), J.ravel() / (n - 1), np.zeros(n * n)]
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="xy")
    i, j = i.ravel(), j.ravel()
    v00, v10, v01, v11 = j * n + i, j * n + i + 1, (j + 1) * n + i, (j + 1) * n + i + 1
    even = (i + j) % 2 == 0
    t1 = np.where(even[:, None], np.c_[v00, v10, v11], np.c_[v00, v10, v01])
    t2 = np.where(even[:, None], np.c_[v00, v11, v01], np.c_[v10, v11, v01])
    F = np.concatenate([t1, t2]).astype(np.int64)
    return V, F


def open_tube(rings=55, segments=32, length=4.0, radius=0.5):
    """Open cylinder along x, centered at the origin: ``rings`` circles of ``segments`` vertices,
    ring r at x = -length/2 + r*length/(rings-1), vertex s at angle 2πs/segments in the y-z plane
    (y = radius cos, z = radius sin). Vertex index r*segments + s. Quads split on alternating
    diagonals (by (r+s) parity; segments must be even). Outward normals.
    Defaults: 1760 vertices, 3456 triangles (the paper's arch has 1756/3508, a closed tube).
    """
    if segments % 2:
        raise ValueError("segments must be even for the alternating split")
    r, s = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    phi = 2 * np.pi * s.ravel() / segments
    x = -length / 2 + r.ravel() * length / (rings - 1)
    V = np.c_[x, radius * np.cos(phi), radius * np.sin(phi)]
    r, s = np.meshgrid(np.arange(rings - 1), np.arange(segments), indexing="ij")
    r, s = r.ravel(), s.ravel()
    s1 = (s + 1) % segments
    a, b, c, d = r * segments + s, r * segments + s1, (r + 1) * segments + s1, (r + 1) * segments + s
    even = (r + s) % 2 == 0
    t1 = np.where(even[:, None], np.c_[a, b, c], np.c_[a, b, d])
    t2 = np.where(even[:, None], np.c_[a, c, d], np.c_[b, c, d])
    F = np.concatenate([t1, t2]).astype(np.int64)
    # orientation: the face normal must point away from the axis
    P = V[F]
    N = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    radial = P.mean(1) * np.array([0.0, 1.0, 1.0])
    if np.einsum("ij,ij->", N, radial) < 0:
        F = F[:, [0, 2, 1]]
    return V, F


# -------------------------------------------------------------------------------------------
# Vertex-pick helpers
# -------------------------------------------------------------------------------------------

def _components(triangles, n_vertices, ids):
    """Connected components (by mesh edges) of the vertex subset ``ids``, largest first."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    ids = np.asarray(ids, dtype=np.int64)
    mask = np.zeros(n_vertices, dtype=bool)
    mask[ids] = True
    E = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    E = E[mask[E[:, 0]] & mask[E[:, 1]]]
    A = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n_vertices, n_vertices))
    _, lab = connected_components(A, directed=False)
    labs, counts = np.unique(lab[ids], return_counts=True)
    order = np.lexsort((labs, -counts))     # largest first, ties by label: deterministic
    return [ids[lab[ids] == labs[o]] for o in order]


def bunny_picks(V, F):
    """Deterministic picks on libigl's ``bunny.off`` (Stanford bunny: +y up, facing -x, so the
    bunny's left is +z).

    - Left front foot: take the bottom layer (y < y_min + 10% of the height), keep its front-most
      part (x < min x of that layer + 5% of the mesh's x extent); this splits into two connected
      components, the two front paws. The left paw is the one with the larger mean z; the foot
      vertex is its lowest vertex (min y, the sole).
    - Ears: the top layer (y > y_min + 80% of the height) splits into two connected components,
      the ears. Each ear's vertex is its highest (max y) vertex, the tip. Left ear = larger
      mean z.

    Returns ``{"foot": i, "left_ear": j, "right_ear": k}``.
    """
    lo, hi = V.min(0), V.max(0)
    ext = hi - lo
    bottom = np.flatnonzero(V[:, 1] < lo[1] + 0.10 * ext[1])
    front = bottom[V[bottom, 0] < V[bottom, 0].min() + 0.05 * ext[0]]
    paws = _components(F, len(V), front)
    if len(paws) < 2:
        raise ValueError("bunny foot pick: front paws not separated")
    left_paw = max(paws[:2], key=lambda c: V[c, 2].mean())
    foot = int(left_paw[np.argmin(V[left_paw, 1])])
    left_ear, right_ear = (int(e[np.argmax(V[e, 1])]) for e in _bunny_ears(V, F))
    return {"foot": foot, "left_ear": left_ear, "right_ear": right_ear}


EAR_CUT = 0.80        # the bunny's ears are what lies above this fraction of its height


def _bunny_ears(V, F):
    """The bunny's two ears: the connected components of the vertices above ``EAR_CUT`` of the
    height, left (larger mean z) first."""
    lo, hi = V.min(0), V.max(0)
    ears = _components(F, len(V), np.flatnonzero(V[:, 1] > lo[1] + EAR_CUT * (hi - lo)[1]))
    if len(ears) < 2:
        raise ValueError("bunny ear pick: ears not separated")
    return sorted(ears[:2], key=lambda c: -V[c, 2].mean())


# -------------------------------------------------------------------------------------------
# Case builders
# -------------------------------------------------------------------------------------------

_BS_PAPER = {"cylinder": "cylinder", "cactus": "cactus", "bar": "twist bar", "plane": None}
# Every case runs on a mode (Settings.mode) with no solver knobs of its own; only the shell's
# thickness stays per case where the figure needs it:
# - the plane moves its handle by 46% of the diagonal, and at the default thickness (1% of the
#   diagonal) the intermediate plastic states of the first steps buckle its bumps (K's
#   eigenvalues from -2e-10 to 1e-9 against a bending scale h³/24 = 4e-8): a shell 4% thick.
# - uniform growth keeps curvatures in this model, so the grown bunny is the scaled shape only
#   as h -> 0: a 0.3% shell.
# - the tube arch starts from a 2% shell, which does not wrinkle on the way to the arch.
_BS_SETTINGS = {"plane": {"thickness": 0.04, "thickness_start": 0.04}}


def _botsch_sorkine(name):
    base = f"botsch_sorkine_2008/{name}"
    V, F = load_mesh(base + ".off")
    status = read_sel(mesh_dir() / (base + ".sel"), len(V))
    T = read_def(mesh_dir() / (base + ".def"))
    fixed = np.flatnonzero(status == 0)
    landmarks = np.flatnonzero(status == 2)
    targets = _apply_h(T, V[landmarks])
    row = _BS_PAPER[name]
    return Case(
        name=name, vertices=V, triangles=F, landmarks=landmarks, targets=targets, fixed=fixed,
        settings=dict(_BS_SETTINGS.get(name, {})), ground_truth=None,
        paper_row=dict(PAPER_TABLE1[row]) if row else None,
        description=(f"Botsch-Sorkine 2008 benchmark {name}.off: fixed = .sel status 0 "
                     f"({len(fixed)}), landmarks = status 2 ({len(landmarks)}) moved by the .def "
                     f"4x4 transform; free = status 1 ({int((status == 1).sum())})."),
    )


def _bunny(name, ears):
    V, F = load_mesh("libigl_tutorial_data/bunny.off")
    picks = bunny_picks(V, F)
    foot = picks["foot"]
    landmarks = np.array([picks[e] for e in ears], dtype=np.int64)
    scale = 1.5
    gt = V[foot] + scale * (V - V[foot])
    return Case(
        name=name, vertices=V, triangles=F, landmarks=landmarks, targets=gt[landmarks].copy(),
        fixed=np.array([foot], dtype=np.int64), settings={"mode": "grow", "thickness": 0.003}, ground_truth=gt,
        paper_row=dict(PAPER_TABLE1["bunny"], note="paper mesh 2503 V; paper row has 9 landmarks"),
        description=(f"Fig. 17c uniform growth: libigl bunny.off, left front foot vertex {foot} "
                     f"fixed, {'+'.join(ears)} tip(s) {landmarks.tolist()} moved to the 1.5x "
                     f"uniform scale about the foot; ground truth = that scaled mesh; grow mode."),
    )


def bunny_ears_picks(V, F):
    """Fig. 17l picks on libigl's ``bunny.off``: the ears are the two components of the top 20% of
    the height (as in :func:`bunny_picks`), each with its tip (highest vertex) and its base (its
    vertices within 2% of the height above that cut); ``held`` is every vertex below the bases'
    top, the whole body.

    Returns ``(tips (2,), bases [(r,), (r,)], held (h,))``, ears in :func:`bunny_picks`' order
    (left, right)."""
    lo, hi = V.min(0), V.max(0)
    cut, band = lo[1] + EAR_CUT * (hi - lo)[1], 0.02 * (hi - lo)[1]
    ears = _bunny_ears(V, F)
    tips = np.array([e[np.argmax(V[e, 1])] for e in ears], dtype=np.int64)
    bases = [np.sort(e[V[e, 1] < cut + band]) for e in ears]
    return tips, bases, np.flatnonzero(V[:, 1] < cut + band)


# The paper holds dots at the bottom and at the ear bases. Holding only those (the bottom 2% and
# the base rings) leaves the body between them free to collapse, so the whole body is held: the
# case is the ears' bend and stretch.
def _bunny_ears_case(degrees=30.0, stretch=1.5):
    """Fig. 17l: both ears bent forward and stretched at once, the body held. Each tip's target
    is its base center plus ``stretch`` x the base-to-tip chord, turned by ``degrees`` toward the
    front (-x) in the plane of the chord and the front (an arc of about twice that angle)."""
    V, F = load_mesh("libigl_tutorial_data/bunny.off")
    tips, bases, held = bunny_ears_picks(V, F)
    t, front = np.radians(degrees), np.array([-1.0, 0.0, 0.0])
    targets = []
    for tip, base in zip(tips, bases):
        center = V[base].mean(0)
        chord = V[tip] - center
        a = chord / np.linalg.norm(chord)
        f = front - (front @ a) * a                    # the front, normal to the chord
        f /= np.linalg.norm(f)
        targets.append(center + stretch * np.linalg.norm(chord) * (np.cos(t) * a + np.sin(t) * f))
    left, right = _bunny_ears(V, F)
    return Case(
        name="bunny_ears", vertices=V, triangles=F, landmarks=tips, targets=np.array(targets),
        fixed=held, settings={}, ground_truth=None, paper_row=None,
        regions={"left ear": left, "right ear": right},
        description=(f"Fig. 17l: libigl bunny.off, everything below the ears' bases held "
                     f"({len(held)} vertices); both ear tips {tips.tolist()} moved to {stretch}x "
                     f"their base-to-tip chord turned {degrees:g} degrees forward (bend and "
                     f"stretch at once)."),
    )


def _sphere():
    V, F = icosphere(3, 1.0)
    axes = [int(np.argmax(V[:, 0])), int(np.argmin(V[:, 0])), int(np.argmax(V[:, 1])),
            int(np.argmin(V[:, 1])), int(np.argmax(V[:, 2])), int(np.argmin(V[:, 2]))]
    landmarks = np.array(axes, dtype=np.int64)
    targets = V[landmarks] * np.array([1.5, 1.0, 1.0])     # x extremes to ±1.5, others stay
    return Case(
        name="sphere", vertices=V, triangles=F, landmarks=landmarks, targets=targets,
        fixed=np.zeros(0, dtype=np.int64), settings={}, ground_truth=None,
        paper_row=dict(PAPER_TABLE1["sphere"]),
        description=("icosphere s=3 r=1 (642 V / 1280 F); 6 landmarks = the axis vertices "
                     "(±1,0,0),(0,±1,0),(0,0,±1); targets: x ones to (±1.5,0,0) (ellipsoid "
                     "1.5:1:1), the 4 others held in place; no fixed vertices (exercises the "
                     "rigid-mode handling, docs/design.md §6)."),
    )


def _squarespike():
    V, F = grid_plate(21)
    n = 21
    i, j = np.arange(n * n) % n, np.arange(n * n) // n
    fixed = np.flatnonzero((i == 0) | (j == 0) | (i == n - 1) | (j == n - 1))
    center = (n // 2) * n + n // 2
    landmarks = np.array([center], dtype=np.int64)
    targets = V[landmarks] + np.array([0.0, 0.0, 0.3])
    return Case(
        name="squarespike", vertices=V, triangles=F, landmarks=landmarks, targets=targets,
        fixed=fixed, settings={}, ground_truth=None, paper_row=dict(PAPER_TABLE1["squarespike"]),
        description=("21x21 flat plate on [0,1]^2 (441 V / 800 F, union-jack split); the 80 "
                     "boundary vertices fixed, center vertex 220 pulled +0.3 along z."),
    )


def _tube():
    rings, segments = 55, 32
    V, F = open_tube(rings, segments, length=4.0, radius=0.5)
    ring = lambda r: np.arange(r * segments, (r + 1) * segments, dtype=np.int64)  # noqa: E731
    fixed = np.concatenate([ring(0), ring(rings - 1)])
    landmarks = ring(rings // 2)
    targets = V[landmarks] + np.array([0.0, 0.0, 1.5])
    return Case(
        name="tube", vertices=V, triangles=F, landmarks=landmarks, targets=targets, fixed=fixed,
        settings={"thickness_start": 0.02}, ground_truth=None,
        paper_row=dict(PAPER_TABLE1["arch"]),
        description=("Fig. 8 arch: open tube along x (length 4, radius 0.5, 55 rings x 32 = "
                     "1760 V / 3456 F); both end rings fixed (64), the middle ring (x = 0, 32 "
                     "landmarks) lifted +1.5 along z, so the tube must grow ~25% in length to "
                     "arch; starting shell 2% thick."),
    )


# -------------------------------------------------------------------------------------------
# Figure cases: gingerman (Fig. 15), beetle (Fig. 10, two setups), checkerboard (Fig. 13),
# armadillo
# -------------------------------------------------------------------------------------------

def _rot_z(points, center, degrees):
    """Rotate points (k, 3) about the z axis through ``center`` by ``degrees`` (counter-clockwise)."""
    a = np.radians(degrees)
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return (np.asarray(points) - center) @ R.T + center


def gingerman_picks(V, F):
    """Deterministic picks on ``woody-hi.off`` (planar, z = 0, +y up, head at the top).

    - Feet: the bottom layer (y < y_min + 10% of the height) splits into two connected components
      (the feet); each foot's vertex is its lowest one (min y, ties by index), left = smaller x.
    - Hands: the left-most and right-most layers (10% of the width each) are one component each
      (the hands); the vertex is the extreme one (min x / max x).
    - Torso: the 5 vertices closest to the bounding-box center.

    Returns ``{"left_foot", "right_foot", "left_hand", "right_hand": int, "torso": (5,) int64}``.
    """
    lo, hi = V.min(0), V.max(0)
    ext = hi - lo
    feet = _components(F, len(V), np.flatnonzero(V[:, 1] < lo[1] + 0.10 * ext[1]))
    if len(feet) < 2:
        raise ValueError("gingerman foot pick: feet not separated")
    feet = sorted(feet[:2], key=lambda c: V[c, 0].mean())
    left_foot, right_foot = (int(c[np.argmin(V[c, 1])]) for c in feet)
    left = np.flatnonzero(V[:, 0] < lo[0] + 0.10 * ext[0])
    right = np.flatnonzero(V[:, 0] > hi[0] - 0.10 * ext[0])
    left_hand = int(left[np.argmin(V[left, 0])])
    right_hand = int(right[np.argmax(V[right, 0])])
    d = np.linalg.norm(V - (lo + hi) / 2, axis=1)
    torso = np.sort(np.argsort(d, kind="stable")[:5]).astype(np.int64)
    return {"left_foot": left_foot, "right_foot": right_foot, "left_hand": left_hand,
            "right_hand": right_hand, "torso": torso}


HEAD_CUT = 0.75      # the gingerman's head is what lies above this fraction of its height


def gingerman_head(V, F):
    """The gingerman's head: the vertices above ``HEAD_CUT`` of the height (the raised hands
    and the arms lie below it), one connected part."""
    lo, hi = V.min(0), V.max(0)
    parts = _components(F, len(V), np.flatnonzero(V[:, 1] > lo[1] + HEAD_CUT * (hi - lo)[1]))
    if len(parts) != 1:
        raise ValueError("gingerman head pick: not one part")
    return parts[0]


def _gingerman():
    V, F = load_mesh("smgp_course/woody-hi.off")
    p = gingerman_picks(V, F)
    center = V[p["torso"]].mean(0)
    feet = [p["left_foot"], p["right_foot"]]
    # legs 1.5x: the feet move down by half their height below the torso center
    drop = 0.5 * (center[1] - V[feet, 1].mean())
    t_feet = V[feet] - np.array([0.0, drop, 0.0])
    # right arm raised 45 degrees about a shoulder 30% of the way from the torso center to the hand
    rh = V[p["right_hand"]]
    shoulder = np.array([center[0] + 0.3 * (rh[0] - center[0]), rh[1], 0.0])
    t_rh = _rot_z(rh[None], shoulder, 45.0)
    landmarks = np.array(feet + [p["right_hand"], p["left_hand"]], dtype=np.int64)
    targets = np.vstack([t_feet, t_rh, V[p["left_hand"]][None]])
    return Case(
        name="gingerman", vertices=V, triangles=F, landmarks=landmarks, targets=targets,
        fixed=p["torso"], settings={}, ground_truth=None, regions={"head": gingerman_head(V, F)},
        paper_row=dict(PAPER_TABLE1["gingerman"], note="paper mesh 10139 V; woody-hi is coarser"),
        description=(f"Fig. 15 2D gingerman: smgp woody-hi.off (planar, z = 0); 5 torso vertices "
                     f"{p['torso'].tolist()} fixed; feet {feet} moved down by {drop:.1f} (legs "
                     f"~1.5x), right hand {p['right_hand']} rotated 45 deg up about its shoulder, "
                     f"left hand {p['left_hand']} held; all targets in the mesh plane."),
    )


def decimated(path, faces):
    """Mesh ``path`` (under :func:`mesh_dir`) decimated by ``igl.decimate`` to ``faces``
    triangles (edge collapses, deterministic), unreferenced vertices dropped."""
    import igl

    V, F = load_mesh(path)
    U, G = igl.decimate(V, F, int(faces))[:2]
    U = np.asarray(U, dtype=np.float64)
    G = np.asarray(G, dtype=np.int64)
    used = np.unique(G)
    remap = np.full(len(U), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return U[used].copy(), remap[G]


def beetle_mesh(faces=3000):
    """libigl ``beetle.off`` (19887 V / 38656 F) :func:`decimated` to ``faces`` triangles. The
    result is one edge-manifold, consistently oriented component (checked with
    ``solver.mesh.Topology``)."""
    return decimated("libigl_tutorial_data/beetle.off", faces)


def _highest_on_symmetry_plane(V, z_from, z_to):
    """The highest vertex (max y) among those near the symmetry plane (|x| < 3% of the width)
    with z between the fractions ``z_from`` and ``z_to`` of the length (beetle axes)."""
    lo, hi = V.min(0), V.max(0)
    zr = (V[:, 2] - lo[2]) / (hi - lo)[2]
    mid = np.abs(V[:, 0] - (lo[0] + hi[0]) / 2) < 0.03 * (hi - lo)[0]
    band = np.flatnonzero(mid & (zr > z_from) & (zr < z_to))
    return int(band[np.argmax(V[band, 1])])


def beetle_picks(V):
    """Picks on the decimated beetle (length along z, +y up, width along x; the front is +z:
    the roof peak is behind the middle and the long flat hood slopes down towards +z).

    - Landmark: among vertices near the symmetry plane (|x| < 3% of the width) in the front
      part (z between 60% and 85% of the length), the highest one (max y). That is the top of
      the windshield (z 0.61), where the roof starts, not the bonnet: :func:`beetle_fig10_picks`
      is the paper's setup.
    - Fixed: the rear (z < z_min + 20% of the length) and the sides of the cabin (|x| > 90% of
      the half width and z below the middle + 10% of the length).
    """
    lo, hi = V.min(0), V.max(0)
    zr = (V[:, 2] - lo[2]) / (hi - lo)[2]
    half = np.abs(V[:, 0] - (lo[0] + hi[0]) / 2)
    fixed = np.flatnonzero((zr < 0.20) | ((half > 0.90 * half.max()) & (zr < 0.60)))
    return _highest_on_symmetry_plane(V, 0.60, 0.85), fixed


def beetle_fig10_picks(V):
    """The paper's Fig. 10 setup on the decimated beetle (axes as in :func:`beetle_picks`):
    "a vertex on the engine hood is moved as landmark to lengthen the car. We also constrain the
    front window to same location" (Table 1: 56 landmarks on the paper's 941 vertices).

    - Hood landmark: among vertices near the symmetry plane (|x| < 3% of the width) on the
      front half of the bonnet (z between 85% and 95% of the length), the highest one. Pulling
      it forward by a quarter of the length with nothing widening (the cross-section there
      extruded) adds about 15% to the capped volume.
    - Window landmarks, held at rest: the vertices with z between 55% and 70% of the length
      above 65% of the height (the bonnet ends at 62% of the height, the roof starts at 93%).
    - Fixed: as :func:`beetle_picks` (the rear and the sides of the cabin).

    Returns (hood, window, fixed)."""
    lo, hi = V.min(0), V.max(0)
    zr, yr = (V[:, 2] - lo[2]) / (hi - lo)[2], (V[:, 1] - lo[1]) / (hi - lo)[1]
    window = np.flatnonzero((zr > 0.55) & (zr < 0.70) & (yr > 0.65))
    _, fixed = beetle_picks(V)
    return _highest_on_symmetry_plane(V, 0.85, 0.95), window, np.setdiff1d(fixed, window)


def _beetle_case(name, V, F, hood, window, fixed, note, description):
    """A Fig. 10 beetle case on mesh (V, F): the ``hood`` vertex moves forward by a quarter of
    the car's length, the ``window`` vertices are landmarks held at rest; ``note`` goes into
    the paper row."""
    landmarks = np.concatenate([[hood], window]).astype(np.int64)
    targets = V[landmarks].copy()
    targets[0, 2] += 0.25 * float(np.ptp(V[:, 2]))
    return Case(
        name=name, vertices=V, triangles=F, landmarks=landmarks, targets=targets,
        fixed=fixed, settings={}, ground_truth=None,
        paper_row=dict(PAPER_TABLE1["beetle"], note=note), description=description,
    )


def _beetle():
    V, F = beetle_mesh(3000)
    hood, fixed = beetle_picks(V)
    return _beetle_case(
        "beetle", V, F, hood, [], fixed,
        "paper mesh 941 V; ours = libigl beetle decimated to 3000 triangles",
        f"Fig. 10 beetle lengthened: libigl beetle.off decimated to {len(F)} triangles "
        f"({len(V)} V); rear 20% and cabin sides fixed ({len(fixed)}); windshield-top vertex "
        f"{hood} moved forward by 25% of the car length.")


def _beetle_fig10():
    V, F = beetle_mesh(3000)
    hood, window, fixed = beetle_fig10_picks(V)
    return _beetle_case(
        "beetle_fig10", V, F, hood, window, fixed,
        "paper mesh 941 V, 56 landmarks; ours = libigl beetle decimated to 3000 triangles",
        f"Fig. 10 beetle lengthened, the paper's setup: libigl beetle.off decimated to {len(F)} "
        f"triangles ({len(V)} V); rear 20% and cabin sides fixed ({len(fixed)}); bonnet vertex "
        f"{hood} moved forward by 25% of the car length, the front window held in place "
        f"({len(window)} landmarks).")


def _checkerboard(n=41, half=2, degrees=90.0):
    V, F = grid_plate(n)
    i, j = np.arange(n * n) % n, np.arange(n * n) // n
    fixed = np.flatnonzero((i == 0) | (j == 0) | (i == n - 1) | (j == n - 1))
    c = n // 2
    landmarks = np.flatnonzero((np.abs(i - c) <= half) & (np.abs(j - c) <= half))
    targets = _rot_z(V[landmarks], V[c * n + c], degrees)
    k = 2 * half + 1
    return Case(
        name="checkerboard", vertices=V, triangles=F, landmarks=landmarks, targets=targets,
        fixed=fixed, settings={}, ground_truth=None, paper_row=None,
        description=(f"Fig. 13 (c) rotational constraint: {n}x{n} flat plate on [0,1]^2 "
                     f"({n * n} V / {len(F)} F); the {len(fixed)} boundary vertices fixed, the "
                     f"central {k}x{k} patch ({len(landmarks)} landmarks) rotated by {degrees:g} "
                     f"deg in-plane about the center."),
    )


def armadillo_picks(V, F):
    """Picks on libigl's ``armadillo.obj`` (+y up): feet = every vertex in the bottom 5% of the
    height (two components); hand = every vertex in the left-most 5% of the width (-x, one
    component: the right hand of the armadillo as it faces +z)."""
    lo, hi = V.min(0), V.max(0)
    ext = hi - lo
    feet = np.flatnonzero(V[:, 1] < lo[1] + 0.05 * ext[1])
    hand = _components(F, len(V), np.flatnonzero(V[:, 0] < lo[0] + 0.05 * ext[0]))[0]
    return feet, np.sort(hand)


def _armadillo(name="armadillo", faces=None):
    """The armadillo scale test; with ``faces``, on the mesh :func:`decimated` to that many
    triangles (``armadillo25k``: the issue's memory target is stated at 25k triangles)."""
    path = "libigl_tutorial_data/armadillo.obj"
    V, F = decimated(path, faces) if faces else load_mesh(path)
    feet, hand = armadillo_picks(V, F)
    lift = 0.2 * float(np.ptp(V[:, 1]))
    mesh = f"libigl armadillo.obj decimated to {len(F)} triangles" if faces else "libigl armadillo.obj"
    return Case(
        name=name, vertices=V, triangles=F, landmarks=hand,
        targets=V[hand] + np.array([0.0, lift, 0.0]), fixed=feet,
        settings={},
        ground_truth=None, paper_row=None,
        description=(f"scale test: {mesh} ({len(V)} V / {len(F)} F); feet (bottom "
                     f"5%, {len(feet)} vertices) fixed; the -x hand (left-most 5%, {len(hand)} "
                     f"landmarks) translated up by 20% of the height."),
    )




def suzanne_picks(V, F):
    """Picks on data/meshes/suzanne.obj (Blender's Monkey: faces -y, +z up, ears along ±x):
    the head (its largest part), its +x ear tip (largest x), the back of the head (largest y)
    and the loose parts (the eyes)."""
    from plastic_deform.solver.mesh import Topology

    comp = Topology(F, len(V)).vertex_component
    head_label = int(np.bincount(comp[comp >= 0]).argmax())
    head = np.flatnonzero(comp == head_label)
    loose = [np.flatnonzero(comp == c) for c in range(comp.max() + 1) if c != head_label]
    return {"ear": int(head[np.argmax(V[head, 0])]), "back": int(head[np.argmax(V[head, 1])]),
            "head": head, "loose": loose}


def _suzanne():
    V, F = _load_mesh_cached(str(REPO_MESHES / "suzanne.obj"))
    V, F = V.copy(), F.copy()
    p = suzanne_picks(V, F)
    pull = 0.8 * np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)
    return Case(
        name="suzanne", vertices=V, triangles=F, landmarks=np.array([p["ear"]]),
        targets=V[[p["ear"]]] + pull, fixed=np.array([p["back"]]), settings={},
        ground_truth=None, paper_row=None,
        description=(f"local edit (Fig. 9's promise): Blender's Suzanne subdivided once "
                     f"({len(V)} V / {len(F)} F, two loose eyes); the +x ear tip {p['ear']} "
                     f"pulled 0.8 up and out, one anchor on the back of the head {p['back']}."),
    )


def _suzanne_face():
    """``suzanne``'s pull on a surface point: the centre of a triangle at the ear tip instead of
    the tip vertex (a face-point landmark)."""
    case = _suzanne()
    ear = int(case.landmarks[0])
    face = int(np.flatnonzero((case.triangles == ear).any(axis=1))[0])
    w = (1 / 3, 1 / 3, 1 / 3)
    centre = case.vertices[case.triangles[face]].mean(axis=0)
    case.name, case.points = "suzanne_face", [(face, w)]
    case.targets = centre + (case.targets - case.vertices[[ear]])
    case.description = case.description.replace(
        f"the +x ear tip {ear}", f"the centre of face {face} at the +x ear tip")
    return case


def _suzanne_ears(name, symmetry):
    """Both of Suzanne's ear tips pulled up and out, mirror images of each other (the +x one as
    in ``suzanne``), the back of the head and the chin held: the same edit with and without
    ``symmetry``."""
    V, F = _load_mesh_cached(str(REPO_MESHES / "suzanne.obj"))
    V, F = V.copy(), F.copy()
    p = suzanne_picks(V, F)
    from plastic_deform.solver.symmetry import mirror_partners

    partner = mirror_partners(V, "x")
    ears = np.array([p["ear"], partner[p["ear"]]])
    on_plane = p["head"][partner[p["head"]] == p["head"]]
    chin = int(on_plane[np.argmin(V[on_plane, 2])])
    pull = 0.8 * np.array([[1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]]) / np.sqrt(2.0)
    return Case(
        name=name, vertices=V, triangles=F, landmarks=ears, targets=V[ears] + pull,
        fixed=np.array(sorted([p["back"], chin])), settings={"symmetry": "x"} if symmetry else {},
        ground_truth=None, paper_row=None,
        description=(f"symmetric edit: both ear tips of Suzanne ({ears[0]}, {ears[1]}) pulled 0.8 "
                     f"up and out, mirror images of each other; the back of the head {p['back']} "
                     f"and the chin {chin} (both on the mirror plane) held"
                     + ("; solved with symmetry about x" if symmetry else "; no symmetry")),
    )


_BUILDERS = {
    "suzanne": _suzanne,
    "suzanne_face": _suzanne_face,
    "suzanne_ears": lambda: _suzanne_ears("suzanne_ears", False),
    "suzanne_ears_sym": lambda: _suzanne_ears("suzanne_ears_sym", True),
    "squarespike": _squarespike,
    "sphere": _sphere,
    "tube": _tube,
    "bunny_grow": lambda: _bunny("bunny_grow", ["left_ear"]),
    "bunny_grow2": lambda: _bunny("bunny_grow2", ["left_ear", "right_ear"]),
    "bunny_ears": _bunny_ears_case,
    "cylinder": lambda: _botsch_sorkine("cylinder"),
    "cactus": lambda: _botsch_sorkine("cactus"),
    "bar": lambda: _botsch_sorkine("bar"),
    "beetle": _beetle,
    "beetle_fig10": _beetle_fig10,
    "checkerboard": _checkerboard,
    "gingerman": _gingerman,
    "armadillo25k": lambda: _armadillo("armadillo25k", 25000),
    "plane": lambda: _botsch_sorkine("plane"),
    "armadillo": _armadillo,
}

#: ``Settings.landmark_tolerance``'s default; a paper case whose Table 1 error is smaller asks for it.
LANDMARK_TOLERANCE = 0.1
#: All case names, smallest first.
CASES = tuple(_BUILDERS)
#: A subset that runs in well under a minute per case.
QUICK = ("squarespike", "sphere", "bunny_grow")


def get_case(name):
    """Build the named case (fresh arrays every call; mesh files are parsed once per process)."""
    try:
        builder = _BUILDERS[name]
    except KeyError:
        raise KeyError(f"unknown case {name!r}; known: {', '.join(CASES)}") from None
    case = builder()
    eps = (case.paper_row or {}).get("landmark_error")
    if eps is not None and eps < LANDMARK_TOLERANCE:
        # The accuracy Table 1 reports for the case is what the case asks for (an artist's
        # setting, not a solver knob): without it a solve stops as soon as it is within 0.1.
        case.settings = {"landmark_tolerance": eps, **case.settings}
    case.landmarks = np.asarray(case.landmarks, dtype=np.int64)
    case.fixed = np.asarray(case.fixed, dtype=np.int64)
    case.targets = np.asarray(case.targets, dtype=np.float64).reshape(-1, 3)
    return case
