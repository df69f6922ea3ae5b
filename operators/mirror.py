"""Mirror partners follow each other: moving a landmark Empty of a symmetric edit moves its
partner to the mirror image (about the plane through the mesh's centre, in the mesh's space).

The plane is the midpoint of the two bound vertices' rest positions along the axis, so no mesh
data is read while dragging.
"""

import bpy
import numpy as np

from . import data


def mirrored(empty):
    """World position (3,) the partner of landmark ``empty`` belongs at, or None when it has
    none (no partner, no mesh, symmetry off)."""
    lm = empty.plastic_landmark
    mate, mesh = lm.mirror, lm.target
    if mate is None or mesh is None or mate.plastic_landmark.mirror != empty:
        return None
    axis = mesh.plastic_deform.symmetry_axis()
    if not axis:
        return None
    a = "xyz".index(axis)
    plane = 0.5 * (lm.rest[a] + mate.plastic_landmark.rest[a])
    local = data.to_object(mesh, np.array([empty.matrix_world.translation]))[0]
    local[a] = 2.0 * plane - local[a]
    m = data.matrix(mesh)
    return m[:3, :3] @ local + m[:3, 3]


@bpy.app.handlers.persistent
def follow(_scene, depsgraph):
    """``depsgraph_update_post``: move the partner of each landmark Empty that moved."""
    for update in depsgraph.updates:
        if not (update.is_updated_transform and isinstance(update.id, bpy.types.Object)):
            continue
        empty = update.id.original
        if empty.type != 'EMPTY':
            continue
        where = mirrored(empty)
        if where is None:
            continue
        mate = empty.plastic_landmark.mirror
        size = max(empty.plastic_landmark.target.dimensions.length, 1e-9)
        if np.linalg.norm(np.array(mate.matrix_world.translation) - where) > 1e-7 * size:
            mw = mate.matrix_world.copy()
            mw.translation = where
            mate.matrix_world = mw      # its own update then finds the pair consistent
