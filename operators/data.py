"""Blender <-> numpy: gather a solve problem from a mesh object and its Empties, write the result.

Everything here runs on the main thread. A ``Problem`` holds only numpy arrays and plain values,
so the worker thread can solve it without touching bpy.
"""

import hashlib
from dataclasses import dataclass

import bpy
import numpy as np

from ..solver import (DegenerateError, LandmarkError, NonManifoldError, OrientationError, PlasticState,
                      SolverError)
from ..solver.symmetry import mirror_fan, mirror_partners

STATE = "plastic_deform_state"  # mesh ID property: (m, 6) plastic state, flattened
STATE_TRIS = "plastic_deform_tris"  # fingerprint of the loop triangles the state belongs to
STATE_ALPHA = "plastic_deform_alpha"  # smoothness weight the state's continuation reached
STATE_THICKNESS = "plastic_deform_thickness"  # shell thickness it reached (fraction of the size)
STATE_BETA = "plastic_deform_beta"  # shape bias it reached (edit mode)
STATE_SPREAD = "plastic_deform_spread"  # widening of the edit's cheap region it reached
#: The continuation a warm start resumes: property name -> PlasticState field.
STATE_CONTINUATION = {STATE_ALPHA: "alpha", STATE_THICKNESS: "thickness", STATE_BETA: "beta",
                      STATE_SPREAD: "spread"}
STATE_KEY = "plastic_deform_key"  # shape key holding the shape that state produced
STATE_SHAPE = "plastic_deform_shape"  # fingerprint of topology + Basis when that key was written
STRETCH = "Plastic Stretch"  # face color attribute: red grows, blue shrinks, white unchanged


class PlasticError(Exception):
    """A problem the artist can fix; the message says what and how."""


@dataclass
class Problem:
    name: str
    uid: int  # session_uid: survives undo, tells a renamed-then-reused name apart
    vertices: np.ndarray  # (n, 3) base (Basis) coordinates, object space
    triangles: np.ndarray  # (m, 3) loop triangles
    polygons: np.ndarray  # (m,) polygon of each loop triangle
    landmarks: list  # k vertex indices, then surface points (loop triangle, (w0, w1, w2))
    targets: np.ndarray  # (k, 3) Empty positions, object space
    weights: np.ndarray  # (k,)
    fixed: list  # anchor vertex indices, then surface anchors (loop triangle, (w0, w1, w2))
    protect: np.ndarray  # (n,) protect weights in [0, 1], or None
    empties: list  # Empty names, parallel to landmarks
    settings: object  # solver Settings
    warm_start: object  # PlasticState or None
    topology: str
    diag: float  # bounding-box diagonal, object space
    scale: float  # object -> world length factor
    key_name: str
    new_key: bool

    def error_text(self, rms):
        """A landmark distance in scene units and in % of the mesh size."""
        return f"{rms * self.scale:.4g} ({100.0 * rms / self.diag:.2f}% of size)"


def mesh_for(context):
    """The mesh object the panel and operators work on: the active mesh, or the mesh of the
    active landmark Empty."""
    obj = context.object
    if obj is not None and obj.type == 'EMPTY':
        obj = obj.plastic_landmark.target
    return obj if obj is not None and obj.type == 'MESH' else None


def base_coords(mesh):
    """Basis shape-key coordinates if there are shape keys, else the mesh vertices; never the
    modifier result."""
    return _coords(mesh.shape_keys.reference_key.data if mesh.shape_keys else mesh.vertices)


def _coords(points):
    """(n, 3) float64 ``co`` of mesh vertices or shape-key points."""
    co = np.empty(len(points) * 3, np.float32)
    points.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def triangles(mesh, mirror_about="", verts=None):
    """(t, 3) triangles and the polygon (t,) each belongs to: Blender's loop triangles, or, for a
    symmetric solve about axis ``mirror_about`` (with the Basis ``verts``), the polygons fanned
    so that mirror polygons give mirror triangles (``solver.symmetry.mirror_fan``)."""
    if mirror_about:
        loops, sizes = _polygon_loops(mesh)
        polys = np.split(loops, np.cumsum(sizes)[:-1]) if len(sizes) else []  # loops in polygon order
        tris, owner = mirror_fan(polys, mirror_partners(verts, mirror_about))
        return tris.astype(np.int32), owner.astype(np.int32)
    mesh.calc_loop_triangles()
    tris = np.empty(len(mesh.loop_triangles) * 3, np.int32)
    mesh.loop_triangles.foreach_get("vertices", tris)
    polys = np.empty(len(mesh.loop_triangles), np.int32)
    mesh.loop_triangles.foreach_get("polygon_index", polys)
    return tris.reshape(-1, 3), polys


def _digest(*arrays):
    h = hashlib.blake2b(digest_size=12)
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _polygon_loops(mesh):
    """The vertex of every loop (l,) and each polygon's loop count (p,)."""
    loops = np.empty(len(mesh.loops), np.int32)
    mesh.loops.foreach_get("vertex_index", loops)
    sizes = np.empty(len(mesh.polygons), np.int32)
    mesh.polygons.foreach_get("loop_total", sizes)
    return loops, sizes


def topology(mesh):
    """Fingerprint of vertex count and polygon connectivity (not coordinates: sculpting keeps
    landmark bindings valid, adding or deleting geometry does not)."""
    return _digest(np.array([len(mesh.vertices)]), *_polygon_loops(mesh))


def landmark_empties(obj):
    """Empties bound to ``obj`` that are in a scene, sorted by name."""
    return sorted((o for o in bpy.data.objects if o.type == 'EMPTY'
                   and o.plastic_landmark.target == obj and o.users_scene), key=lambda o: o.name)


def matrix(obj):
    return np.array(obj.matrix_world, dtype=np.float64)


def _check_transform(obj, what):
    m = matrix(obj)
    if not (np.abs(m) < 1e30).all():  # Blender clamps inf to FLT_MAX; NaN fails this too
        raise PlasticError(f"{what} '{obj.name}' has an invalid transform (NaN or infinite "
                           "values). Clear its location, rotation and scale.")
    return m


def to_object(obj, world):
    """World points (k, 3) into ``obj``'s space (handles rotation, non-uniform scale, parents)."""
    inv = np.linalg.inv(matrix(obj))
    return world @ inv[:3, :3].T + inv[:3, 3]


def group_weights(obj, name, what):
    """(n,) weights of vertex group ``name`` (0 where a vertex is not in it), or None if unset."""
    if not name:
        return None
    group = obj.vertex_groups.get(name)
    if group is None:
        raise PlasticError(f"{what} vertex group '{name}' no longer exists on '{obj.name}'. "
                           "Pick another one or clear the field.")
    gi, weights = group.index, np.zeros(len(obj.data.vertices))
    for v in obj.data.vertices:
        for g in v.groups:
            if g.group == gi:
                weights[v.index] = g.weight
    return weights


def anchor_vertices(obj):
    weights = group_weights(obj, obj.plastic_deform.anchor_group, "Anchor")
    return np.zeros(0, np.int64) if weights is None else np.flatnonzero(weights > 0.5)


def _update_depsgraph():
    layer = getattr(bpy.context, "view_layer", None)
    if layer is not None:
        layer.update()  # matrix_world of moved Empties is only fresh after an update


def gather(obj, **overrides):
    """Copy everything the solver needs out of Blender. Raises PlasticError with an artist-facing
    message when the object cannot be solved."""
    if obj is None or obj.type != 'MESH':
        raise PlasticError("Select a mesh object to solve.")
    mesh = obj.data
    if mesh.is_editmode:
        raise PlasticError(f"'{obj.name}' is in Edit Mode. Leave Edit Mode (Tab) to solve.")
    _update_depsgraph()
    m = _check_transform(obj, "Object")
    if abs(np.linalg.det(m[:3, :3])) < 1e-12:
        raise PlasticError(f"Object '{obj.name}' has zero scale on some axis. Apply or fix its scale.")

    verts = base_coords(mesh)
    settings = obj.plastic_deform
    solver_settings = settings.solver_settings(**overrides)
    loop_tris, loop_polys = triangles(mesh)            # what face landmarks are bound to
    tris, polys = ((loop_tris, loop_polys) if not solver_settings.symmetry else
                   triangles(mesh, solver_settings.symmetry, verts))
    if len(tris) == 0:
        raise PlasticError(f"'{obj.name}' has no faces. Plastic Deform needs a surface.")
    topo = topology(mesh)
    n = len(verts)

    fixed = set(anchor_vertices(obj).tolist())
    pulls = {}  # vertex -> (Empty, world position, weight)
    points = []  # surface landmarks: (Empty, (face, barycentric), object-space target, weight)
    held = []  # surface anchors: (face, barycentric)
    for e in landmark_empties(obj):
        lm = e.plastic_landmark
        if lm.face >= 0:
            if lm.anchor:
                held.append(_surface_binding(e, loop_tris, topo))
            else:
                points.append(_surface_landmark(obj, e, loop_tris, topo))
            continue
        if lm.vertex < 0 or lm.vertex >= n or lm.topology != topo:
            raise PlasticError(
                f"The mesh was edited after '{e.name}' was bound (vertex {lm.vertex} no longer "
                "matches). Use Rebind Landmarks, or delete and re-add it.")
        world = _check_transform(e, "Empty")[:3, 3]
        if lm.anchor:
            fixed.add(lm.vertex)
        elif lm.vertex in pulls:
            raise PlasticError(f"'{pulls[lm.vertex][0].name}' and '{e.name}' are bound to the same "
                               f"vertex {lm.vertex}. Delete one of them.")
        else:
            pulls[lm.vertex] = (e, world, lm.weight)
    for v in fixed:
        pulls.pop(v, None)  # an anchored vertex is held, not pulled
    if not pulls and not points:
        raise PlasticError(f"'{obj.name}' has no landmarks to pull. Select vertices in Edit Mode "
                           "and use Add Landmarks, then move the Empties (anchors alone move nothing).")

    if tris is not loop_tris:   # the symmetric split: the same points on the solve's triangles
        def split(f, bary):
            return _on_triangles(np.array(bary) @ verts[loop_tris[f]],
                                 np.flatnonzero(polys == loop_polys[f]), tris, verts)
        points = [(e, split(*binding), t, w) for e, binding, t, w in points]
        held = [split(*binding) for binding in held]
    order = sorted(pulls)
    weights = [pulls[v][2] for v in order] + [p[3] for p in points]
    if not any(w > 0 for w in weights):
        raise PlasticError(f"Every landmark of '{obj.name}' has weight 0. Give at least one a "
                           "positive weight.")
    targets = np.vstack([to_object(obj, np.array([pulls[v][1] for v in order]).reshape(-1, 3))]
                        + [p[2] for p in points])
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    return Problem(
        name=obj.name, uid=obj.session_uid, vertices=verts, triangles=tris, polygons=polys,
        landmarks=[int(v) for v in order] + [p[1] for p in points], targets=targets,
        weights=np.array(weights, np.float64), fixed=[int(v) for v in sorted(fixed)] + held,
        empties=[pulls[v][0].name for v in order] + [p[0].name for p in points],
        protect=group_weights(obj, settings.protect_group, "Protect"),
        settings=solver_settings,
        warm_start=saved_state(mesh, tris, topo, verts) if settings.warm_start else None,
        topology=topo, diag=float(np.linalg.norm(hi - lo)) or 1.0,
        scale=float(abs(np.linalg.det(m[:3, :3])) ** (1.0 / 3.0)),
        key_name=settings.key_name or "Plastic Deform", new_key=settings.new_key)


def _surface_binding(empty, tris, topo):
    """``(face, barycentric)`` of an Empty bound to a face of the loop triangles ``tris``; a
    locked one is a surface anchor, held exactly by the solver wherever its Empty is."""
    lm = empty.plastic_landmark
    if not (lm.face < len(tris) and lm.topology == topo and tuple(tris[lm.face]) == tuple(lm.corners)):
        raise PlasticError(
            f"The mesh was edited after '{empty.name}' was bound (face {lm.face} no longer "
            "matches). Use Rebind Landmarks, or delete and re-add it.")
    return int(lm.face), tuple(float(w) for w in lm.barycentric)


def _surface_landmark(obj, empty, tris, topo):
    """``(empty, (face, barycentric), target (1, 3) object space, weight)`` of an Empty bound to
    a face."""
    binding = _surface_binding(empty, tris, topo)
    world = _check_transform(empty, "Empty")[:3, 3]
    return empty, binding, to_object(obj, world.reshape(1, 3)), empty.plastic_landmark.weight


def _on_triangles(point, faces, tris, verts):
    """``(face, barycentric)`` of ``point`` (3,) on the one of triangles ``faces`` (indices into
    ``tris``) that holds it: the one whose barycentric coordinates are least negative (the
    point's projection on a non-planar polygon), clamped to the triangle."""
    best = None
    for f in faces:
        a, b, c = verts[tris[f]]
        uv = np.linalg.lstsq(np.stack([b - a, c - a], axis=1), point - a, rcond=None)[0]
        w = np.array([1.0 - uv.sum(), uv[0], uv[1]])
        if best is None or w.min() > best[2].min():
            best = (int(f), w, w)
    f, w, _ = best
    w = np.clip(w, 0.0, None)
    return f, tuple(float(x) for x in w / w.sum())


def rest_points(verts, tris, empties):
    """Rest positions (k, 3) of the vertices or surface points ``empties`` are bound to (in
    ``verts``' space), and the mask (k,) of those whose binding fits the mesh."""
    rest, valid = np.zeros((len(empties), 3)), np.zeros(len(empties), bool)
    for i, e in enumerate(empties):
        lm = e.plastic_landmark
        if lm.face >= 0 and lm.face < len(tris) and tuple(tris[lm.face]) == tuple(lm.corners):
            rest[i], valid[i] = np.array(lm.barycentric) @ verts[tris[lm.face]], True
        elif lm.face < 0 and 0 <= lm.vertex < len(verts):
            rest[i], valid[i] = verts[lm.vertex], True
    return rest, valid


def saved_state(mesh, tris, topo=None, verts=None):
    """The plastic state of the last solve, if it belongs to these triangles, with the α,
    thickness, bias and spread its continuation reached and, while the shape key it wrote still
    exists and the topology and Basis are those it was solved on, that key's coordinates as the
    starting shape (thin shells have several equilibria: starting there finds the same one)."""
    if STATE not in mesh or mesh.get(STATE_TRIS) != _digest(tris):
        return None
    state = PlasticState.from_array(np.array(mesh[STATE], np.float64).reshape(-1, 6))
    for name, field in STATE_CONTINUATION.items():
        if mesh.get(name) is not None:
            setattr(state, field, float(mesh[name]))
    keys = mesh.shape_keys
    key = keys.key_blocks.get(mesh.get(STATE_KEY, "")) if keys else None
    if key is not None and key != keys.reference_key:
        topo = topology(mesh) if topo is None else topo
        verts = base_coords(mesh) if verts is None else verts
        if mesh.get(STATE_SHAPE) == _shape_digest(topo, verts):
            state.vertices = key_coords(key)
    return state


def _shape_digest(topo, verts):
    return _digest(np.frombuffer(topo.encode(), np.uint8), np.asarray(verts, np.float32))


def key_coords(key):
    return _coords(key.data)


def object_of(uid, name=None):
    """The object with session_uid ``uid`` (``name``: where it most likely is), or None."""
    obj = bpy.data.objects.get(name) if name else None
    if obj is not None and obj.session_uid == uid:
        return obj
    return next((o for o in bpy.data.objects if o.session_uid == uid), None)


def find(problem):
    """Re-fetch the solved object on the main thread; refuse when it changed under the solve."""
    obj = bpy.data.objects.get(problem.name)
    if obj is None or obj.session_uid != problem.uid or obj.type != 'MESH':
        raise PlasticError(f"'{problem.name}' was renamed or deleted during the solve; "
                           "the result was not written.")
    if obj.data.is_editmode:
        raise PlasticError(f"'{problem.name}' is in Edit Mode; the result was not written. "
                           "Leave Edit Mode and solve again.")
    if topology(obj.data) != problem.topology or not np.array_equal(
            base_coords(obj.data), problem.vertices):
        raise PlasticError(f"'{problem.name}' was edited during the solve; the result was not "
                           "written. Solve again.")
    return obj


def write_key(problem, vertices, key_name=None, obj=None):
    """Write ``vertices`` into the result shape key (relative to Basis, value 1, made active):
    ``key_name`` if given (an existing key), else the problem's key -- a new one per solve with
    *New Key per Solve*. ``obj``: what :func:`find` just returned for ``problem`` (else it is
    found here). Returns the key."""
    obj = obj if obj is not None else find(problem)
    mesh = obj.data
    if mesh.shape_keys is None:
        obj.shape_key_add(name="Basis", from_mix=False)
    keys = mesh.shape_keys
    key = keys.key_blocks.get(key_name) if key_name else (
        None if problem.new_key else keys.key_blocks.get(problem.key_name))
    if key is None or key == keys.reference_key:
        key = obj.shape_key_add(name=problem.key_name, from_mix=False)
    key.relative_key = keys.reference_key
    key.data.foreach_set("co", np.asarray(vertices, np.float32).ravel())
    key.value = 1.0
    obj.active_shape_key_index = keys.key_blocks.find(key.name)
    mesh.update()
    return key


class KeySnapshot:
    """The result shape key of ``obj`` before solves write into it, to put back: key
    ``key_name`` if the object has it (the solves overwrite it; its coordinates, value and
    relative key return), else none (the solves add one, named in ``key_name`` once written:
    it is removed, and so is the Basis the solves added)."""

    def __init__(self, obj, key_name):
        keys = obj.data.shape_keys
        self.had_keys = keys is not None
        self.active = obj.active_shape_key_index
        key = keys.key_blocks.get(key_name) if key_name and keys is not None else None
        if key is not None and key == keys.reference_key:
            key = None  # write_key adds a key next to the Basis then
        self.existing = key is not None
        self.key_name = key.name if key is not None else None
        if key is not None:
            self.coords = key_coords(key)
            self.value, self.relative = key.value, key.relative_key.name

    def restore(self, obj, value=None):
        """Put the key back (``value``: the key's value instead of its old one)."""
        mesh = obj.data
        keys = mesh.shape_keys
        key = keys.key_blocks.get(self.key_name) if keys is not None and self.key_name else None
        if key is not None and not self.existing:
            obj.shape_key_remove(key)
            keys = mesh.shape_keys
            if not self.had_keys and len(keys.key_blocks) == 1 and np.array_equal(
                    key_coords(keys.reference_key), vertex_coords(mesh)):
                obj.shape_key_clear()  # the Basis the solves added, unchanged: drop it too
        elif key is not None:
            key.data.foreach_set("co", self.coords.astype(np.float32).ravel())
            key.value = self.value if value is None else value
            key.relative_key = keys.key_blocks.get(self.relative, keys.reference_key)
        if mesh.shape_keys is not None:
            obj.active_shape_key_index = min(self.active, len(mesh.shape_keys.key_blocks) - 1)
        mesh.update()


def vertex_coords(mesh):
    return _coords(mesh.vertices)


def write(problem, result, key_name=None):
    """Write ``result`` as a shape key relative to Basis (see :func:`write_key`) and keep its
    plastic state on the mesh, with the continuation it reached. Returns the key name."""
    key = write_key(problem, result.vertices, key_name)
    mesh = key.id_data.user  # the Key datablock belongs to this mesh
    plastic = result.plastic
    state = np.asarray(plastic.as_array(), np.float64)
    mesh[STATE] = state.ravel()
    mesh[STATE_TRIS] = _digest(problem.triangles)
    for name, field in STATE_CONTINUATION.items():
        value = getattr(plastic, field)
        if value is None:
            mesh.pop(name, None)
        else:
            mesh[name] = float(value)
    mesh[STATE_KEY] = key.name
    mesh[STATE_SHAPE] = _shape_digest(problem.topology, problem.vertices)
    _write_stretch(mesh, problem.polygons, state)
    mesh.update()
    return key.name


def _write_stretch(mesh, polys, state):
    """Face colors from the area change of the plastic stretch U = [[s0, s1], [s1, s2]]:
    log2(det U) mapped red (growth) / white / blue (shrink), saturating at 2x."""
    area = np.maximum(state[:, 0] * state[:, 2] - state[:, 1] ** 2, 1e-12)
    tri = np.log2(area)
    count = np.bincount(polys, minlength=len(mesh.polygons))
    t = np.clip(np.bincount(polys, tri, len(mesh.polygons)) / np.maximum(count, 1), -1.0, 1.0)
    rgba = np.ones((len(t), 4), np.float32)
    rgba[:, 0] -= np.maximum(-t, 0)
    rgba[:, 1] -= np.abs(t)
    rgba[:, 2] -= np.maximum(t, 0)
    attr = mesh.attributes.get(STRETCH)
    if attr is not None and (attr.domain != 'FACE' or attr.data_type != 'FLOAT_COLOR'):
        mesh.attributes.remove(attr)
        attr = None
    if attr is None:
        attr = mesh.attributes.new(STRETCH, 'FLOAT_COLOR', 'FACE')
    attr.data.foreach_set("color", rgba.ravel())


def explain(obj, problem, err):
    """Turn a SolverError into an artist message, selecting the offending elements on the mesh
    (or the offending Empties). The message follows the error's type and the elements it names."""
    if not isinstance(err, SolverError):
        return PlasticError(f"Solver failed: {err}")
    elements = err.elements
    if obj is None or obj.type != 'MESH' or obj.data.is_editmode:
        return PlasticError(str(err))
    if isinstance(err, LandmarkError) and "landmarks" in elements:
        names = [problem.empties[i] for i in np.ravel(elements["landmarks"]) if i < len(problem.empties)]
        for name in names:
            bpy.data.objects[name].select_set(True)
        return PlasticError(f"{err} Landmarks: {', '.join(names)} (selected).")
    kind, count = _select(obj.data, problem, elements)
    if not count:
        return PlasticError(str(err))
    if isinstance(err, NonManifoldError):
        return PlasticError(f"Mesh has {count} non-manifold edges (selected). "
                            "Plastic Deform needs a manifold surface.")
    if isinstance(err, OrientationError):
        return PlasticError(f"Face normals disagree across {count} edges (selected). "
                            "Recalculate them (Mesh > Normals > Recalculate Outside).")
    if isinstance(err, DegenerateError):
        return PlasticError(f"Mesh has {count} zero-area faces (selected). Dissolve or merge "
                            "them (Mesh > Clean Up > Degenerate Dissolve).")
    return PlasticError(f"{err} ({count} {kind} selected)")


def _select(mesh, problem, elements):
    """Select the offending edges / faces / vertices in the mesh data (Tab shows them)."""
    nv, ne, nf = len(mesh.vertices), len(mesh.edges), len(mesh.polygons)
    vsel, fsel = np.zeros(nv, bool), np.zeros(nf, bool)
    ev = np.empty(ne * 2, np.int32)
    mesh.edges.foreach_get("vertices", ev)
    ev = np.sort(ev.reshape(-1, 2), axis=1)
    if "edges" in elements:
        pairs = np.sort(np.asarray(elements["edges"]).reshape(-1, 2), axis=1)
        wanted = set(map(tuple, pairs.tolist()))
        esel = np.array([p in wanted for p in map(tuple, ev.tolist())], bool)
        vsel[ev[esel].ravel()] = True
        kind, count = "edges", len(pairs)
    elif "triangles" in elements:
        t = np.asarray(elements["triangles"]).ravel()
        t = t[(t >= 0) & (t < len(problem.polygons))]
        fsel[problem.polygons[t]] = True
        vsel[problem.triangles[t].ravel()] = True
        esel = vsel[ev].all(axis=1)
        kind, count = "triangles", len(t)
    elif "vertices" in elements:
        v = np.asarray(elements["vertices"]).ravel()
        vsel[v[(v >= 0) & (v < nv)]] = True
        esel = np.zeros(ne, bool)
        kind, count = "vertices", len(v)
    else:
        return None, 0
    mesh.vertices.foreach_set("select", vsel)
    mesh.edges.foreach_set("select", esel)
    mesh.polygons.foreach_set("select", fsel)
    return kind, count
