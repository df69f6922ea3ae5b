"""Operators under ``bpy.ops.plastic_deform``."""

import bmesh
import bpy
import numpy as np
from bpy.props import BoolProperty, StringProperty
from mathutils import Vector

from ..solver.errors import list_some
from ..solver.symmetry import mirror_partners
from . import api, data, jobs
from .common import cancel_modal, leave_edit_mode, modal_tick, run_modal


def _landmark_collection(obj, scene):
    """The collection holding ``obj``'s landmark Empties, created (and linked) on demand."""
    settings = obj.plastic_deform
    coll = settings.collection
    if coll is None:
        coll = bpy.data.collections.new(f"{obj.name} Landmarks")
        settings.collection = coll
    if coll not in scene.collection.children_recursive:
        scene.collection.children.link(coll)
    return coll


def _bind(empty, obj, vertex, rest, topo):
    lm = empty.plastic_landmark
    lm.target, lm.vertex, lm.rest, lm.topology = obj, int(vertex), rest, topo
    lm.face = -1


def _bind_point(empty, obj, face, corners, bary, rest, topo):
    """Bind ``empty`` to the point ``bary`` (3,) of loop triangle ``face`` (vertices ``corners``)."""
    lm = empty.plastic_landmark
    lm.target, lm.vertex, lm.face, lm.corners = obj, -1, int(face), [int(c) for c in corners]
    lm.barycentric, lm.rest, lm.topology = bary, rest, topo


def barycentric(p, a, b, c):
    """Weights (3,) >= 0 summing to 1 with w0 a + w1 b + w2 c = p, for p on triangle abc (each
    (3,)); the rounding of a closest-point query that lands a hair outside is clipped."""
    e1, e2, d = b - a, c - a, p - a
    g = np.array([[e1 @ e1, e1 @ e2], [e1 @ e2, e2 @ e2]])
    u, v = np.linalg.solve(g, [d @ e1, d @ e2])
    w = np.clip([1.0 - u - v, u, v], 0.0, None)
    return w / w.sum()


def _closest_point(verts, tris, candidates, point):
    """(triangle, barycentric (3,), closest point (3,)) over the loop triangles ``candidates``."""
    from mathutils.geometry import closest_point_on_tri

    best = None
    for t in candidates:
        a, b, c = (Vector(verts[i]) for i in tris[t])
        q = np.array(closest_point_on_tri(Vector(point), a, b, c))
        d = np.linalg.norm(q - point)
        if best is None or d < best[0]:
            best = (d, int(t), q)
    _, t, q = best
    return t, barycentric(q, *verts[tris[t]]), q


def _nearest_on_surface(verts, tris, point):
    """(triangle, barycentric (3,), point (3,)) of the surface point nearest ``point``: a BVH
    over the loop triangles, the triangles the solver works on."""
    from mathutils.bvhtree import BVHTree

    tree = BVHTree.FromPolygons([tuple(v) for v in verts], tris.tolist(), all_triangles=True)
    q, _, t, _ = tree.find_nearest(Vector(point))
    return t, barycentric(np.array(q), *verts[tris[t]]), np.array(q)


def _new_landmark(obj, coll, location):
    """An unbound landmark Empty at ``location`` (world), linked into ``coll``."""
    empty = bpy.data.objects.new(f"{obj.name} Landmark", None)
    empty.empty_display_type = 'SPHERE'
    empty.empty_display_size = max(0.015 * obj.dimensions.length, 1e-4)
    empty.location = location
    coll.objects.link(empty)
    return empty


def _shown_coords(obj, depsgraph):
    """Vertex positions (n, 3) as the viewport shows them (shape keys, deforming modifiers), or
    the Basis when modifiers change the vertex count."""
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        if len(mesh.vertices) == len(obj.data.vertices):
            return data.vertex_coords(mesh)
    finally:
        evaluated.to_mesh_clear()
    return data.base_coords(obj.data)


def _link_mirror_partners(made, existing, mate_of, new_mate):
    """Link each new landmark Empty (``made``: key -> Empty) with the one at its mirror key,
    ``mate_of(key)``: the partner's key, ``key`` itself (on the plane: no partner needed) or None
    (no partner). ``existing`` (key -> Empty) is reused where it has one; ``new_mate(key)`` makes
    and binds the others. Returns (number of Empties added, keys without a partner)."""
    added, lonely = 0, []
    for key, empty in list(made.items()):
        mate_key = mate_of(key)
        if mate_key is None:
            lonely.append(key)
            continue
        if mate_key == key:
            continue
        mate = existing.get(mate_key)
        if mate is None:
            mate = existing[mate_key] = new_mate(mate_key)
            added += 1
        empty.plastic_landmark.mirror, mate.plastic_landmark.mirror = mate, empty
    return added, lonely


def _mirror_setup(obj, axis, faces):
    """What both kinds of mirror partner need: Basis coordinates, the vertex mirror map, the
    topology fingerprint, the coordinates Edit Mode shows (the active key), and the landmarks
    already bound of that kind (key -> Empty)."""
    mesh = obj.data
    rest = data.base_coords(mesh)
    topo = data.topology(mesh)
    shown = np.array([v.co for v in bmesh.from_edit_mesh(mesh).verts], np.float64)
    existing = {(lm.face if faces else lm.vertex): e for e, lm in
                ((e, e.plastic_landmark) for e in data.landmark_empties(obj))
                if lm.topology == topo and (lm.face >= 0) == faces}
    return rest, mirror_partners(rest, axis), topo, shown, existing


def _mirror_partners(obj, made, axis, anchor, coll):
    """Give each new vertex landmark (``made``: vertex -> Empty) a partner at its vertex's mirror
    partner. Returns (number of Empties added, vertices without a partner)."""
    rest, partner, topo, shown, existing = _mirror_setup(obj, axis, faces=False)

    def new_mate(v):
        mate = _new_landmark(obj, coll, obj.matrix_world @ Vector(shown[v]))
        _bind(mate, obj, v, rest[v], topo)
        mate.plastic_landmark.anchor = anchor
        return mate

    return _link_mirror_partners(made, existing, lambda v: int(partner[v]) if partner[v] >= 0 else None,
                                 new_mate)


def _mirror_face_partners(obj, made, axis, anchor, coll):
    """The same for new face landmarks (``made``: loop triangle -> Empty at its polygon's
    centre): the partner sits at the centre of the mirror polygon. Returns (number of Empties
    added, polygons without a mirror polygon)."""
    mesh = obj.data
    rest, partner, topo, shown, existing = _mirror_setup(obj, axis, faces=True)
    tris, polys = data.triangles(mesh)
    polygon_of = {frozenset(p.vertices): p.index for p in mesh.polygons}
    points = {}  # mirror triangle -> (barycentric, rest point) of the mirror polygon's centre

    def mate_of(t):
        corners = list(mesh.polygons[int(polys[t])].vertices)
        mirror = polygon_of.get(frozenset(partner[corners].tolist())) if (partner[corners] >= 0).all() else None
        if mirror is None or mirror == polys[t]:    # no mirror polygon, or it straddles the plane
            return None if mirror is None else t
        centre = rest[list(mesh.polygons[mirror].vertices)].mean(axis=0)
        u, bary, point = _closest_point(rest, tris, np.flatnonzero(polys == mirror), centre)
        points[u] = bary, point
        return u

    def new_mate(u):
        bary, point = points[u]
        mate = _new_landmark(obj, coll, obj.matrix_world @ Vector(bary @ shown[tris[u]]))
        _bind_point(mate, obj, u, tris[u], bary, point, topo)
        mate.plastic_landmark.anchor = anchor
        return mate

    added, lonely = _link_mirror_partners(made, existing, mate_of, new_mate)
    return added, [int(polys[t]) for t in lonely]


def _bind_nearest(obj, empties, points, coll=None):
    """Bind each Empty to the Basis vertex of ``obj`` nearest its point (object space), and
    link it into ``coll`` unless it is there already."""
    from scipy.spatial import cKDTree

    verts = data.base_coords(obj.data)
    nearest = cKDTree(verts).query(np.asarray(points, np.float64))[1]
    topo = data.topology(obj.data)
    for e, v in zip(empties, nearest):
        _bind(e, obj, v, verts[v], topo)
        if coll is not None and e.name not in coll.objects:
            coll.objects.link(e)


def _empty(name):
    obj = bpy.data.objects.get(name)
    return obj if obj is not None and obj.type == 'EMPTY' else None


class _AddsLandmarks:
    """What the operators that add landmark Empties share: undo, and the anchor option."""

    bl_options = {'REGISTER', 'UNDO'}

    anchor: BoolProperty(name="Anchor", description="Add them as anchors, held fixed while solving")


class PLASTIC_DEFORM_OT_add_landmarks(_AddsLandmarks, bpy.types.Operator):
    """Add one landmark Empty per selected vertex (in face select mode: at each selected face's
    centre); move the Empties, then Solve"""

    bl_idname = "plastic_deform.add_landmarks"
    bl_label = "Add Landmarks"

    @classmethod
    def poll(cls, context):
        return context.mode == 'EDIT_MESH' and context.edit_object is not None

    def execute(self, context):
        obj = context.edit_object
        faces = tuple(context.tool_settings.mesh_select_mode) == (False, False, True)
        picked = (_picked_faces if faces else _picked_vertices)(obj)
        what = "faces" if faces else "vertices"
        if not picked:
            self.report({'ERROR'}, f"Select the {what} to pull first (Edit Mode, "
                        f"{'face' if faces else 'vertex'} select).")
            return {'CANCELLED'}
        topo = data.topology(obj.data)
        bound = {lm.face if faces else lm.vertex
                 for lm in (e.plastic_landmark for e in data.landmark_empties(obj))
                 if lm.topology == topo and (lm.face >= 0) == faces}
        coll = _landmark_collection(obj, context.scene)
        mw = obj.matrix_world
        made = {}
        for key, shown, bind, args in picked:
            if key in bound:
                continue
            empty = _new_landmark(obj, coll, mw @ Vector(shown))
            bind(empty, obj, *args, topo)
            empty.plastic_landmark.anchor = self.anchor
            made[key] = empty
        added, skipped = len(made), len(picked) - len(made)
        note = f" ({skipped} {what} already had one)" if skipped else ""
        axis, lonely = obj.plastic_deform.symmetry_axis(), []
        if axis:
            mates, lonely = (_mirror_face_partners if faces else _mirror_partners)(
                obj, made, axis, self.anchor, coll)
            added += mates
            if lonely:
                note += (f"; {len(lonely)} selected {what} have no mirror partner about "
                         f"{axis.upper()} (the mesh is not symmetric there): {list_some(lonely)}")
        self.report({'WARNING'} if lonely else {'INFO'},
                    f"Added {added} landmarks to '{obj.name}'{note}.")
        return {'FINISHED'}


def _picked_vertices(obj):
    """``(vertex, shown position, _bind, its arguments)`` per selected vertex of ``obj`` in
    Edit Mode; the mesh data is updated from Edit Mode."""
    mesh = obj.data
    bm = bmesh.from_edit_mesh(mesh)
    keys = mesh.shape_keys
    # Edit Mode shows the active key; the binding's rest position is always the Basis.
    layer = (bm.verts.layers.shape.get(keys.reference_key.name)
             if keys and obj.active_shape_key_index != 0 else None)
    picked = [(v.index, v.co.copy(), _bind, (v.index, (v[layer] if layer else v.co).copy()))
              for v in bm.verts if v.select]
    obj.update_from_editmode()
    return picked


def _picked_faces(obj):
    """``(triangle, shown position, _bind_point, its arguments)`` per selected face of ``obj``
    in Edit Mode: its centre (vertex mean, Basis) on the nearest of its loop triangles (an
    n-gon's centre may lie on any of them, or off a bent one)."""
    bm = bmesh.from_edit_mesh(obj.data)
    shown = np.array([v.co for v in bm.verts], np.float64)  # Edit Mode shows the active key
    selected = [f.index for f in bm.faces if f.select]
    obj.update_from_editmode()
    mesh = obj.data
    verts, (tris, polys) = data.base_coords(mesh), data.triangles(mesh)
    picked = []
    for p in selected:
        centre = verts[list(mesh.polygons[p].vertices)].mean(axis=0)
        t, bary, rest = _closest_point(verts, tris, np.flatnonzero(polys == p), centre)
        picked.append((t, bary @ shown[tris[t]], _bind_point, (t, tris[t], bary, rest)))
    return picked


class PLASTIC_DEFORM_OT_add_landmark_at_cursor(_AddsLandmarks, bpy.types.Operator):
    """Add a landmark Empty on the surface point of the mesh nearest the 3D cursor"""

    bl_idname = "plastic_deform.add_landmark_at_cursor"
    bl_label = "Add Landmark at Cursor"

    @classmethod
    def poll(cls, context):
        return context.mode in ('OBJECT', 'EDIT_MESH') and data.mesh_for(context) is not None

    def execute(self, context):
        obj = data.mesh_for(context)
        mesh = obj.data
        shown = None
        if mesh.is_editmode:
            # Edit Mode keeps its changes in the bmesh: flush them into the mesh (Edit Mode stays
            # on, nothing is lost) so the binding is on the mesh the solver will see; found on
            # the surface Edit Mode shows (the active key).
            shown = np.array([v.co for v in bmesh.from_edit_mesh(mesh).verts], np.float64)
            obj.update_from_editmode()
        tris, _ = data.triangles(mesh)
        if not len(tris):
            self.report({'ERROR'}, f"'{obj.name}' has no faces to put a landmark on.")
            return {'CANCELLED'}
        # Found on the surface as shown (a solved key, an armature), bound at rest on the Basis.
        if shown is None:
            shown = _shown_coords(obj, context.evaluated_depsgraph_get())
        cursor = data.to_object(obj, np.array([context.scene.cursor.location]))[0]
        t, bary, point = _nearest_on_surface(shown, tris, cursor)
        coll = _landmark_collection(obj, context.scene)
        empty = _new_landmark(obj, coll, obj.matrix_world @ Vector(point))
        _bind_point(empty, obj, t, tris[t], bary, bary @ data.base_coords(mesh)[tris[t]],
                    data.topology(mesh))
        empty.plastic_landmark.anchor = self.anchor
        self.report({'INFO'}, f"Added a landmark on face {t} of '{obj.name}'.")
        return {'FINISHED'}


class PLASTIC_DEFORM_OT_bind_landmarks(bpy.types.Operator):
    """Bind the selected Empties to the nearest vertex of the active mesh"""

    bl_idname = "plastic_deform.bind_landmarks"
    bl_label = "Bind Selected Empties"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return context.mode == 'OBJECT' and obj is not None and obj.type == 'MESH'

    def execute(self, context):
        obj = context.active_object
        empties = [o for o in context.selected_objects if o.type == 'EMPTY']
        if not empties:
            self.report({'ERROR'}, "Select the Empties to bind, then the mesh last (active).")
            return {'CANCELLED'}
        local = data.to_object(obj, np.array([e.matrix_world.translation for e in empties]))
        _bind_nearest(obj, empties, local, _landmark_collection(obj, context.scene))
        self.report({'INFO'}, f"Bound {len(empties)} Empties to '{obj.name}'.")
        return {'FINISHED'}


class PLASTIC_DEFORM_OT_rebind_landmarks(bpy.types.Operator):
    """After editing the mesh, bind every landmark to the vertex (or, bound to a face, the
    surface point) nearest its old rest position"""

    bl_idname = "plastic_deform.rebind_landmarks"
    bl_label = "Rebind Landmarks"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        obj = data.mesh_for(context)
        return obj is not None and not obj.data.is_editmode

    def execute(self, context):
        obj = data.mesh_for(context)
        empties = data.landmark_empties(obj)
        if not empties:
            self.report({'ERROR'}, f"'{obj.name}' has no landmarks.")
            return {'CANCELLED'}
        on_faces = [e for e in empties if e.plastic_landmark.face >= 0]
        on_vertices = [e for e in empties if e.plastic_landmark.face < 0]
        if on_vertices:
            _bind_nearest(obj, on_vertices, [e.plastic_landmark.rest for e in on_vertices])
        if on_faces:
            verts, (tris, _), topo = (data.base_coords(obj.data), data.triangles(obj.data),
                                      data.topology(obj.data))
            for e in on_faces:
                t, bary, rest = _nearest_on_surface(verts, tris, np.array(e.plastic_landmark.rest))
                _bind_point(e, obj, t, tris[t], bary, rest, topo)
        self.report({'INFO'}, f"Rebound {len(empties)} landmarks of '{obj.name}'.")
        return {'FINISHED'}


class PLASTIC_DEFORM_OT_remove_landmark(bpy.types.Operator):
    """Delete this landmark Empty"""

    bl_idname = "plastic_deform.remove_landmark"
    bl_label = "Remove Landmark"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(name="Empty")

    def execute(self, context):
        empty = _empty(self.name)
        if empty is None:
            self.report({'ERROR'}, f"No landmark Empty named '{self.name}'.")
            return {'CANCELLED'}
        bpy.data.objects.remove(empty)
        return {'FINISHED'}


class PLASTIC_DEFORM_OT_reset_landmarks(bpy.types.Operator):
    """Move landmark Empties back onto their vertex's or surface point's rest position (all of
    them without a name)"""

    bl_idname = "plastic_deform.reset_landmarks"
    bl_label = "Reset Landmarks"
    bl_options = {'REGISTER', 'UNDO'}

    name: StringProperty(name="Empty", description="Only this Empty; empty resets all")

    @classmethod
    def poll(cls, context):
        return data.mesh_for(context) is not None

    def execute(self, context):
        if self.name:
            empty = _empty(self.name)
            empties = [empty] if empty is not None and empty.plastic_landmark.target else []
        else:
            empties = data.landmark_empties(data.mesh_for(context))
        for e in empties:
            world = e.plastic_landmark.target.matrix_world @ Vector(e.plastic_landmark.rest)
            m = e.matrix_world.copy()
            m.translation = world
            e.matrix_world = m
        return {'FINISHED'} if empties else {'CANCELLED'}


class PLASTIC_DEFORM_OT_solve(bpy.types.Operator):
    """Deform the mesh so its landmark vertices reach their Empties (result: a shape key)"""

    bl_idname = "plastic_deform.solve"
    bl_label = "Solve"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        obj = data.mesh_for(context)
        return obj is not None and jobs.running(obj) is None

    def execute(self, context):
        obj = data.mesh_for(context)
        leave_edit_mode(context, obj)
        try:
            problem, result, key = api.run(obj, verbose=True)
        except data.PlasticError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self.report({'INFO'}, jobs.summary(problem, result, key))
        return {'FINISHED'}

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)  # no event loop: timers would never fire
        obj = data.mesh_for(context)
        leave_edit_mode(context, obj)
        try:
            self.job = jobs.start(obj, preview=True)
        except data.PlasticError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        return run_modal(self, context)

    def modal(self, context, event):
        return modal_tick(self, context, event, self.job, self.job.cancel.set)

    def cancel(self, context):
        cancel_modal(self, context, self.job)


class PLASTIC_DEFORM_OT_cancel(bpy.types.Operator):
    """Stop the running solve of this mesh; the mesh stays unchanged"""

    bl_idname = "plastic_deform.cancel"
    bl_label = "Cancel Solve"

    @classmethod
    def poll(cls, context):
        return jobs.running(data.mesh_for(context)) is not None

    def execute(self, context):
        jobs.running(data.mesh_for(context)).cancel.set()
        return {'FINISHED'}


CLASSES = (PLASTIC_DEFORM_OT_add_landmarks, PLASTIC_DEFORM_OT_add_landmark_at_cursor,
           PLASTIC_DEFORM_OT_bind_landmarks, PLASTIC_DEFORM_OT_rebind_landmarks,
           PLASTIC_DEFORM_OT_remove_landmark, PLASTIC_DEFORM_OT_reset_landmarks, PLASTIC_DEFORM_OT_solve,
           PLASTIC_DEFORM_OT_cancel)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
