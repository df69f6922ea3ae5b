"""Where the shape may change: the per-face bias profile of a local edit, falloff and protection.

The paper's bias β |p − p0|² (Eq. 18) is uniform. A uniform bias cannot make an edit local in
the right place: strong, it stiffens the pulled region as much as the rest (a hump is bought by
lengthening legs); weak, one pull grows the whole part. ``edit`` mode weights it per face by the
distance from the pulled landmarks,

    w_f = smoothstep((d_f − r0 σ) / ((r1 − r0) σ)) + w_near,    smoothstep(t) = 3t² − 2t³ on [0, 1],

``d_f`` the straight-line distance of face f's rest centroid from the nearest pulled landmark
(bounding-box diagonal 1), r0 = max(0.1, the longest pull) (moving a point by D with bounded
strain takes a region of about that size) and r1 = r0 + 0.2, σ the *spread*: plastic change is
cheap near the pull and costly far from it. While the landmarks are not reached the Gauss-Newton loop widens the cheap region
(σ ×3, ``gauss_newton.py``) until it covers the mesh, and only then lowers β, so an edit that
needs the whole part (bending a bar by its ends) still gets it, with the least change far from
the pull. The near weight is not zero: a bent tube with no bias gets its axial strain more
cheaply by necking.

The near weight rises from ``W_NEAR`` to 1 as the anchors hold more of the surface (share h of
the area whose vertices are all anchored, from ``HELD_LOW`` to ``HELD_HIGH``):

    w_near = W_NEAR + (1 − W_NEAR) smoothstep((h − HELD_LOW) / (HELD_HIGH − HELD_LOW)).

Anchors that hold most of the shape already say where it may change, and all of what is left is
near the pull: a near weight of 1e-2 then leaves nothing that asks for the *least* change, and
the path widens what it lengthens (bunny ears held at the head, pulled 1.5× longer, grew to
2.2× their area, 1.27× across; with w_near = 1, 1.5–1.7×). Where the anchors hold little, the
far bias keeps the rest of the shape and the near region must stay cheap.

A *falloff* radius R makes the region hard: faces farther than R are frozen (their plastic DoFs
stay at p0 exactly), the bias ramps up over [R/3, R] and does not spread. *Protect* weights (per
vertex, in [0, 1]) add a bias that never relaxes: a face's weight ω (mean of its vertices)
multiplies it by ω / (1 − ω), and ω = 1 freezes the face.

Straight-line rather than geodesic distance: it needs no connected path (loose parts, holes),
costs one nearest-neighbour query, and on the measured cases (a quadruped's back, an open head's
snout, Suzanne's ear) the region it picks is the one a geodesic ball would.
"""

from dataclasses import dataclass

import numpy as np

from .errors import SolverError

NEAR_RADIUS = 0.1       # edit mode: bias ramps from w_near at r0 = max(NEAR_RADIUS, longest
RAMP = 0.2              # pull) to 1 + w_near at r0 + RAMP (fractions of the diagonal)
W_NEAR = 1e-2           # relative bias where the artist pulls
SPREAD = 3.0            # factor by which continuation widens the cheap region
PULLED = 1e-3           # a landmark whose target is this far from its rest position is pulled
PROTECT_BIAS = 10.0     # protect bias per unit of ω / (1 − ω), relative to the landmark term
HELD_LOW, HELD_HIGH = 0.5, 0.9   # anchored share of the area over which w_near rises to 1


def smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@dataclass(frozen=True)
class Locality:
    """Where one solve may change the plastic state.

    ``distance`` (m,): of each face from the pulled landmarks, or None when the bias is uniform
    (``grow``); ``radii`` (r0, r1) of the ramp; ``spreads``: whether continuation may widen it;
    ``held`` (m,): a bias of its own that never relaxes (protect); ``frozen`` (m,) bool: faces
    whose plastic DoFs stay at p0; ``near``: the relative bias w_near at the pull.
    """
    distance: np.ndarray
    radii: tuple
    spreads: bool
    held: np.ndarray
    frozen: np.ndarray
    near: float = W_NEAR

    @property
    def free_dofs(self):
        """(6m,) bool: plastic DoFs the optimization may change."""
        return np.repeat(~self.frozen, 6)

    def relaxed(self, spread=1.0):
        """(m,) multipliers of β with the cheap region widened by ``spread`` (σ)."""
        if self.distance is None:
            return np.ones(len(self.frozen))
        r0, r1 = self.radii
        return smoothstep((self.distance - r0 * spread) / ((r1 - r0) * spread)) + self.near

    def covers(self, spread):
        """True once the cheap region at ``spread`` reaches every face: widening is done."""
        return not self.spreads or self.distance is None or \
            self.radii[0] * spread >= self.distance.max()


def pulled_landmarks(rest, targets):
    """Indices of the pulled landmarks (all of them when none moved), from their rest positions
    (k, 3) and targets (k, 3)."""
    moved = np.linalg.norm(targets - rest, axis=1) > PULLED
    return np.flatnonzero(moved) if moved.any() else np.arange(len(rest))


def face_distances(X, faces, points):
    """Straight-line distance (m,) of each face's centroid from the nearest of ``points`` (k, 3)."""
    from scipy.spatial import cKDTree

    centroids = X[faces].mean(axis=1)
    return cKDTree(points).query(centroids)[0]


def near_weight(X, faces, anchored):
    """w_near of the module docstring from the anchored vertices (n,) bool."""
    area = np.linalg.norm(np.cross(X[faces[:, 1]] - X[faces[:, 0]], X[faces[:, 2]] - X[faces[:, 0]]),
                          axis=1)
    held = area[anchored[faces].all(axis=1)].sum() / max(area.sum(), 1e-300)
    return W_NEAR + (1.0 - W_NEAR) * float(smoothstep((held - HELD_LOW) / (HELD_HIGH - HELD_LOW)))


def face_protection(faces, protect):
    """Per-face weight ω (m,): the mean of its vertices' protect weights (n,)."""
    return protect[faces].mean(axis=1)


def check_protect(n_vertices, protect):
    """Normalize ``protect`` ([[vertex, weight], ...] or an (n,) array, or None) to (n,) weights."""
    if protect is None:
        return np.zeros(n_vertices)
    a = np.asarray(protect, dtype=np.float64)
    if a.ndim == 1 and len(a) == n_vertices:
        weights = a
    elif a.ndim == 2 and a.shape[1] == 2:
        index = a[:, 0]
        if not np.isfinite(index).all() or (index != np.round(index)).any() \
                or (index < 0).any() or (index >= n_vertices).any():
            raise SolverError(f"protect: vertex indices must be integers in 0..{n_vertices - 1}")
        weights = np.zeros(n_vertices)
        weights[index.astype(np.int64)] = a[:, 1]
    elif a.size == 0:
        return np.zeros(n_vertices)
    else:
        raise SolverError(f"protect: expected [[vertex, weight], ...] or {n_vertices} weights, "
                          f"got shape {a.shape}")
    bad = ~np.isfinite(weights) | (weights < 0) | (weights > 1)
    if bad.any():
        raise SolverError(f"protect: weights must be in [0, 1] ({int(bad.sum())} are not)",
                          vertices=np.flatnonzero(bad))
    return weights


def locality(X, faces, rest, targets, mode, falloff, protect, anchored=None):
    """The :class:`Locality` of a solve on the normalized mesh (diagonal 1).

    X (n, 3), faces (m, 3), the landmarks' rest positions (k, 3) with targets (k, 3); mode "edit" or "grow";
    falloff R (0 = everywhere); protect (n,) weights in [0, 1]; anchored (n,) bool or None.
    """
    frozen, d = np.zeros(len(faces), bool), None
    pulled = pulled_landmarks(rest, targets)
    if mode == "edit" or falloff > 0:
        d = face_distances(X, faces, rest[pulled])
    if falloff > 0:
        frozen |= d > falloff
    r0 = max(NEAR_RADIUS, np.linalg.norm(targets - rest, axis=1)[pulled].max())
    radii = (falloff / 3, falloff) if falloff > 0 else (r0, r0 + RAMP)
    omega = face_protection(faces, protect)
    frozen |= omega >= 1.0
    held = np.where(frozen, 0.0, PROTECT_BIAS * omega / np.maximum(1.0 - omega, 1e-12))
    near = W_NEAR if anchored is None else near_weight(X, faces, anchored)
    return Locality(d if mode == "edit" else None, radii, falloff == 0, held, frozen, near)
