"""Errors raised for bad input. Each names the problem and carries the offending elements."""

import numpy as np


class SolverError(ValueError):
    """Bad input to the solver.

    ``elements`` maps a kind ("edges", "triangles", "vertices", "landmarks", ...) to the
    offending indices (an int array), so callers such as the Blender operator can select them.
    """

    def __init__(self, message, **elements):
        super().__init__(message)
        self.elements = {k: np.asarray(v) for k, v in elements.items()}


class MeshError(SolverError):
    """The mesh cannot be solved on: non-manifold, badly oriented, degenerate, unreadable."""


class NonManifoldError(MeshError):
    """Edges shared by more than two triangles (``edges=``)."""


class OrientationError(MeshError):
    """Neighbors traverse a shared edge in the same direction: normals disagree (``edges=``)."""


class DegenerateError(MeshError):
    """Zero-area triangles, or triangles that repeat a vertex (``triangles=``)."""


class LandmarkError(SolverError):
    """Landmarks or anchors are inconsistent: out of range, non-finite, duplicated, empty."""


def list_some(items, limit=8):
    """``"a, b, c, ... (+N more)"`` for error messages that name offending elements."""
    items = [str(i) for i in items]
    head = ", ".join(items[:limit])
    return head + (f", ... (+{len(items) - limit} more)" if len(items) > limit else "")
