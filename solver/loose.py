"""Loose parts follow the surface they sit in (eyes in their sockets, buttons on a coat).

A connected part with no landmark and no anchor has nothing that moves it: the solve leaves it
where it was, and the deformed surface around it swallows it or leaves it behind. Instead each
such part is bound, at rest, to the vertices of the solved parts nearest to it (its *patch*),
and moved by the transform that best maps the patch's rest positions onto their deformed ones
(Kabsch; with a uniform scale in ``grow`` mode, Umeyama), so it keeps its place on the surface.
"""

from dataclasses import dataclass

import numpy as np

PATCH_NEIGHBOURS = 4    # nearest solved vertices per loose vertex that make up its part's patch


@dataclass(frozen=True)
class Binding:
    """A loose part (its component label and vertices (q,)), its patch (r,) of solved vertices
    with their weights (r,), and the solved part that holds most of the patch."""
    part: int
    vertices: np.ndarray
    patch: np.ndarray
    weights: np.ndarray
    host: int


def bind(X, vertex_component, loose_parts, solved_parts):
    """A :class:`Binding` per loose part (component labels), to the nearest solved vertices.

    X (n, 3) rest positions; vertex_component (n,) labels; returns [] without solved parts."""
    from scipy.spatial import cKDTree

    solved = np.flatnonzero(np.isin(vertex_component, list(solved_parts)))
    if not len(solved) or not len(loose_parts):
        return []
    tree = cKDTree(X[solved])
    k = min(PATCH_NEIGHBOURS, len(solved))
    bindings = []
    for c in loose_parts:
        verts = np.flatnonzero(vertex_component == c)
        dist, near = tree.query(X[verts], k=k)
        near, dist = np.reshape(near, -1), np.reshape(dist, -1)
        patch = np.unique(near)
        # Nearer patch vertices count more: the socket, not the far side of the head.
        weight = np.zeros(len(patch))
        np.maximum.at(weight, np.searchsorted(patch, near), 1.0 / (dist + 1e-6 * dist.max() + 1e-12))
        hosts = vertex_component[solved[patch]]
        host = int(np.bincount(hosts, weights=weight).argmax())
        bindings.append(Binding(int(c), verts, solved[patch], weight / weight.sum(), host))
    return bindings


def fit_transform(rest, moved, weights, scale=False):
    """(s, Q, t) minimizing Σ w |s Q rest + t − moved|² (Q a rotation; s = 1 unless ``scale``)."""
    mu_r, mu_m = weights @ rest, weights @ moved
    a, b = rest - mu_r, moved - mu_m
    U, S, Vt = np.linalg.svd((b * weights[:, None]).T @ a)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    Q = U @ np.diag([1.0, 1.0, d]) @ Vt
    s = 1.0
    if scale:
        spread = float(weights @ (a * a).sum(axis=1))
        s = float((S * [1.0, 1.0, d]).sum() / spread) if spread > 0 else 1.0
    return s, Q, mu_m - s * Q @ mu_r


def follow(X, deformed, bindings, scale=False):
    """``deformed`` with each bound part moved by its patch's transform (a new (n, 3) array)."""
    out = deformed.copy()
    for b in bindings:
        s, Q, t = fit_transform(X[b.patch], deformed[b.patch], b.weights, scale)
        out[b.vertices] = s * X[b.vertices] @ Q.T + t
    return out
