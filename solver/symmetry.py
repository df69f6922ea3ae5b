"""Mirror symmetry: the mirror map of a mesh and of its plastic DoFs (docs/design.md §15).

The mirror plane is normal to axis ``a`` through the centre of the rest bounding box; the
reflection is ``R = I − 2 e_a e_aᵀ`` about that plane. A mesh is symmetric when every vertex
``X_i`` reflects onto a vertex ``X_π(i)`` (within :data:`TOLERANCE` of the diagonal) and every
face onto a face ``t' = σ(t)``. Plastic DoFs map linearly, face by face (``p_{t'} = T_t p_t``):

    θ_{t'} = −R θ_t                  (an axial vector: R exp([θ]×) R = exp([−Rθ]×))
    U_{t'} = Q_t U_t Q_tᵀ,  Q_t = B_{t'}ᵀ R B_t   (the physical stretch B U Bᵀ, reflected)

``B`` are the faces' orthonormal rest frames; ``Q_t`` is 2×2 orthogonal. The elastic energy is
invariant: E(mirror(x); S p) = E(x; p). A solve whose landmarks and anchors are mirror-closed
therefore has a symmetric solution, and projecting each step onto ``p = S p`` keeps round-off and
buckling from breaking it.
"""

from dataclasses import dataclass

import numpy as np

from .equilibrium import Rigid
from .errors import LandmarkError, MeshError, list_some
from .forms import SYM_BASIS, orthonormal_frames
from .linalg import normalize

AXES = {"x": 0, "y": 1, "z": 2}
TOLERANCE = 1e-5   # largest distance of a reflected vertex from its partner (fraction of the diagonal)


@dataclass(frozen=True)
class Mirror:
    """The mirror map of one mesh: ``axis`` (0, 1, 2) and plane coordinate ``plane``;
    ``vertices`` (n,) the partner π(i) of each vertex, ``faces`` (m,) the partner σ(t) of each
    face; ``stretch`` (m, 3, 3) maps s_t to s_{σ(t)}, ``rotation`` (3,) the diagonal of −R."""
    axis: int
    plane: float
    vertices: np.ndarray
    faces: np.ndarray
    stretch: np.ndarray
    rotation: np.ndarray

    def reflect(self, points):
        """Points (k, 3) reflected about the plane."""
        out = np.array(points, dtype=float, copy=True)
        out[:, self.axis] = 2.0 * self.plane - out[:, self.axis]
        return out

    def positions(self, x):
        """The mirror image of a configuration x (n, 3): vertex i goes where π(i) is reflected."""
        return self.reflect(x[self.vertices])

    def plastic(self, p):
        """S p: the plastic state (m, 6) whose forms are the mirror image of p's."""
        out = np.empty_like(p)
        out[self.faces, :3] = np.einsum("mij,mj->mi", self.stretch, p[:, :3])
        out[self.faces, 3:] = p[:, 3:] * self.rotation
        return out

    def symmetric_plastic(self, p):
        """The nearest mirror-symmetric state (p + S p) / 2 (S is an involution)."""
        return 0.5 * (p + self.plastic(p))

    def symmetric_positions(self, x):
        """(x + mirror(x)) / 2."""
        return 0.5 * (x + self.positions(x))

    def reflection(self):
        """R (3, 3): the reflection's linear part."""
        return np.diag(-self.rotation)

    def elements(self):
        """(faces (e,), weights (e,)): one face of each mirror pair, weight 2, and the faces that
        are their own image, weight 1. On symmetric x and p their weighted energies sum to E."""
        t = np.arange(len(self.faces))
        keep = t <= self.faces
        return t[keep], np.where(self.faces[keep] == t[keep], 1.0, 2.0)

    def plastic_projection(self):
        """(I + S) / 2 (6m, 6m) csr: p onto the nearest mirror-symmetric state (:meth:`plastic`
        as a matrix)."""
        import scipy.sparse as sp

        m = len(self.faces)
        i, j = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
        rows = np.concatenate([(6 * self.faces[:, None, None] + i).ravel(),
                               (6 * self.faces[:, None] + 3 + np.arange(3)).ravel()])
        cols = np.concatenate([(6 * np.arange(m)[:, None, None] + j).ravel(),
                               (6 * np.arange(m)[:, None] + 3 + np.arange(3)).ravel()])
        vals = np.concatenate([self.stretch.ravel(), np.tile(self.rotation, m)])
        S = sp.csr_matrix((vals, (rows, cols)), shape=(6 * m, 6 * m))
        return (0.5 * (sp.identity(6 * m, format="csr") + S)).tocsr()


def _partners(X, a):
    """(partner (n,) of each vertex or -1, plane coordinate) for the mirror normal to axis index
    ``a`` through the bounding-box centre."""
    from scipy.spatial import cKDTree

    lo, hi = X.min(axis=0), X.max(axis=0)
    plane, diag = 0.5 * (lo[a] + hi[a]), float(np.linalg.norm(hi - lo)) or 1.0
    reflected = X.copy()
    reflected[:, a] = 2.0 * plane - X[:, a]
    dist, partner = cKDTree(X).query(reflected)
    partner[(dist > TOLERANCE * diag) | (partner[partner] != np.arange(len(X)))] = -1
    return partner, plane


def mirror_partners(X, axis):
    """(n,) the vertex each vertex of X (n, 3) reflects onto, -1 where there is none within
    :data:`TOLERANCE` of the size."""
    return _partners(np.asarray(X, dtype=float), AXES[axis] if isinstance(axis, str) else int(axis))[0]


def mirror_fan(polygons, partner):
    """Triangles (t, 3) and their polygon indices (t,) of polygons (lists of vertex indices) fanned
    so that mirror polygons get mirror triangles: each polygon fans from its vertex with the
    smallest mirror-invariant label min(v, π(v)). (The fan of the mirror polygon, which runs the
    other way round, then starts at the partner vertex and gives exactly the reflected triangles.)
    ``partner`` (n,) from :func:`mirror_partners`; vertices without one label themselves."""
    label = np.where(partner >= 0, np.minimum(np.arange(len(partner)), partner), np.arange(len(partner)))
    tris, owner = [], []
    for i, poly in enumerate(polygons):
        poly = list(poly)
        start = int(np.argmin(label[poly]))
        poly = poly[start:] + poly[:start]
        tris += [(poly[0], poly[j], poly[j + 1]) for j in range(1, len(poly) - 1)]
        owner += [i] * (len(poly) - 2)
    return np.array(tris, dtype=np.int64).reshape(-1, 3), np.array(owner, dtype=np.int64)


def mirror_map(X, faces, axis):
    """The :class:`Mirror` of rest mesh X (n, 3), faces (m, 3) about the bounding-box centre
    plane normal to ``axis`` ("x", "y", "z" or 0..2). Raises MeshError naming the vertices or
    faces without a mirror partner."""
    a = AXES[axis] if isinstance(axis, str) else int(axis)
    partner, plane = _partners(X, a)
    bad = np.flatnonzero(partner < 0)
    name = "xyz"[a]
    if bad.size:
        raise MeshError(f"the mesh is not mirror-symmetric about {name}: {bad.size} vertices have "
                        f"no partner within {TOLERANCE:g} of the size: {list_some(bad)}", vertices=bad)
    key = {tuple(sorted(f)): t for t, f in enumerate(faces.tolist())}
    mirrored = [key.get(tuple(sorted(partner[f]))) for f in faces.tolist()]
    missing = np.array([t for t, u in enumerate(mirrored) if u is None], dtype=np.int64)
    if missing.size:
        raise MeshError(f"the mesh is not mirror-symmetric about {name}: {missing.size} triangles "
                        f"have no mirrored triangle: {list_some(missing)} (a polygon that straddles "
                        "the plane cannot be split symmetrically)", triangles=missing)
    sigma = np.array(mirrored, dtype=np.int64)
    B, _ = orthonormal_frames(X, faces)
    R = np.ones(3)
    R[a] = -1.0
    Q = np.einsum("mki,k,mkj->mij", B[sigma], R, B)            # B_σ(t)ᵀ R B_t, (m, 2, 2)
    images = np.einsum("mik,ckl,mjl->mcij", Q, SYM_BASIS, Q)   # Q E_c Qᵀ for the basis E_c
    stretch = np.stack([images[:, :, 0, 0], images[:, :, 0, 1], images[:, :, 1, 1]], axis=1)
    return Mirror(a, plane, partner, sigma, stretch, -R)


def mirrored_landmarks(mirror, W, targets, weights, diag):
    """Landmarks closed under the mirror. ``W`` (k, n) csr holds the landmark points (rows of
    vertex weights: a vertex or a barycentric surface point); a point's mirror image is its row
    with the columns permuted by π. Each landmark without its mirror image among the others gets
    it, with the reflected target; a landmark that is its own image (on the plane) has its
    target projected onto the plane, where a symmetric result keeps it. An image given with a
    target that is not the reflection (within :data:`TOLERANCE` of ``diag``) raises
    LandmarkError. Returns (W, targets, weights)."""
    import scipy.sparse as sp

    W = sp.csr_matrix(W)
    images = W[:, mirror.vertices].tocsr()        # row i's point, reflected: columns j <- π(j)

    def key(M, i):
        row = M.getrow(i)
        order = np.argsort(row.indices)
        return tuple(zip(row.indices[order].tolist(), np.round(row.data[order], 12).tolist()))

    index = {key(W, i): i for i in range(W.shape[0])}
    mate = np.array([index.get(key(images, i), -1) for i in range(W.shape[0])])
    k = W.shape[0]
    targets = np.array(targets, dtype=float, copy=True)
    on_plane = mate == np.arange(k)
    targets[on_plane, mirror.axis] = mirror.plane
    reflected = mirror.reflect(targets)
    paired = np.flatnonzero(mate >= 0)
    bad = paired[np.linalg.norm(targets[mate[paired]] - reflected[paired], axis=1) > TOLERANCE * diag]
    if bad.size:
        raise LandmarkError(f"with symmetry, landmarks {list_some(bad)} and their mirror partners "
                            "must have mirrored targets", landmarks=bad)
    add = np.flatnonzero(mate < 0)
    return (sp.vstack([W, images[add]]).tocsr(), np.concatenate([targets, reflected[add]]),
            np.concatenate([weights, np.asarray(weights)[add]]))


def mirror_gauge(mirror, X, vertices, anchors, tol=1e-6):
    """Gauge pins and rigid DoFs of one part in a solve on the mirror-symmetric displacements
    (:class:`~.shell.Dofs` with a mirror), like :func:`~.equilibrium.rigid_gauge`, or None where
    this is not handled (the solve then runs on the whole mesh). Symmetric displacements leave
    only the rigid motions that commute with the mirror free: translations along the plane and
    rotations about its normal n. A part that is its own mirror image is pinned by anchors not on
    one line, or on a line in the plane (the spin about such a line is not symmetric); one
    anchor, or anchors on a line along n, leave the rotation about n free: the plane vertex
    farthest from that axis is held along its circle, and the rotation is a rigid DoF. A part
    whose image is another part needs anchors not on one line. Returns ``(pins, rigid)``."""
    P = X[vertices]
    scale = np.ptp(P, axis=0).max() or 1.0
    A = np.asarray(anchors, dtype=np.float64).reshape(-1, 3)
    rank = 0
    if len(A):
        sv = np.linalg.svd(A - A.mean(0), compute_uv=False)
        rank = 1 + int((sv > tol * scale).sum())
    if rank >= 3:
        return {}, None
    own_image = mirror.vertices[vertices[0]] in set(vertices.tolist())
    if not own_image or rank == 0:
        return None
    n = np.zeros(3)
    n[mirror.axis] = 1.0
    o = A[0]
    if rank == 2:
        d = normalize((A - A.mean(0))[np.argmax(np.linalg.norm(A - A.mean(0), axis=1))])
        if abs(d @ n) < tol:
            return {}, None
        if abs(abs(d @ n) - 1.0) > tol:
            return None
    plane = vertices[mirror.vertices[vertices] == vertices]
    off = X[plane] - o
    off -= np.outer(off @ n, n)
    reach = np.linalg.norm(off, axis=1)
    if not len(plane) or reach.max() <= tol * scale:
        return None
    c = int(np.argmax(reach))
    t = normalize(np.cross(n, off[c]))
    frame = np.stack([n, t, np.cross(n, t)], axis=1)
    return ({int(plane[c]): (frame, np.array([False, True, False]))},
            Rigid(vertices, o.copy(), n[:, None], np.zeros((3, 0))))
