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


def _mirror_partners(obj, bm, made, axis, new_landmark):
    """Give each new landmark Empty (``made``: vertex -> Empty) a partner Empty at its vertex's
    mirror partner, reusing a landmark already bound there, and link the two. Returns (number of
    Empties added, vertices without a partner)."""
    rest = data.base_coords(obj.data)
    partner = mirror_partners(rest, axis)
    topo = data.topology(obj.data)
    existing = {e.plastic_landmark.vertex: e for e in data.landmark_empties(obj)
                if e.plastic_landmark.topology == topo}
    bm.verts.ensure_lookup_table()
    added, lonely = 0, []
    for index, empty in list(made.items()):
        mate_vertex = int(partner[index])
        if mate_vertex < 0:
            lonely.append(index)
            continue
        if mate_vertex == index:                     # on the plane: its own partner
            continue
        mate = existing.get(mate_vertex)
        if mate is None:
            mate = existing[mate_vertex] = new_landmark(
                mate_vertex, bm.verts[mate_vertex].co.copy(), rest[mate_vertex])
            added += 1
        empty.plastic_landmark.mirror, mate.plastic_landmark.mirror = mate, empty
    return added, lonely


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


class PLASTIC_DEFORM_OT_add_landmarks(bpy.types.Operator):
    """Add one landmark Empty per selected vertex; move the Empties, then Solve"""

    bl_idname = "plastic_deform.add_landmarks"
    bl_label = "Add Landmarks"
    bl_options = {'REGISTER', 'UNDO'}

    anchor: BoolProperty(name="Anchor", description="Add them as anchors, held fixed while solving")

    @classmethod
    def poll(cls, context):
        return context.mode == 'EDIT_MESH' and context.edit_object is not None

    def execute(self, context):
        obj = context.edit_object
        mesh = obj.data
        bm = bmesh.from_edit_mesh(mesh)
        keys = mesh.shape_keys
        # Edit Mode shows the active key; the binding's rest position is always the Basis.
        layer = (bm.verts.layers.shape.get(keys.reference_key.name)
                 if keys and obj.active_shape_key_index != 0 else None)
        picked = [(v.index, v.co.copy(), (v[layer] if layer else v.co).copy())
                  for v in bm.verts if v.select]
        if not picked:
            self.report({'ERROR'}, "Select the vertices to pull first (Edit Mode, vertex select).")
            return {'CANCELLED'}
        obj.update_from_editmode()
        topo = data.topology(mesh)
        bound = {e.plastic_landmark.vertex for e in data.landmark_empties(obj)
                 if e.plastic_landmark.topology == topo}
        coll = _landmark_collection(obj, context.scene)
        size = max(0.015 * obj.dimensions.length, 1e-4)
        mw = obj.matrix_world

        def new_landmark(index, shown, rest):
            empty = bpy.data.objects.new(f"{obj.name} Landmark", None)
            empty.empty_display_type = 'SPHERE'
            empty.empty_display_size = size
            empty.location = mw @ shown
            _bind(empty, obj, index, rest, topo)
            empty.plastic_landmark.anchor = self.anchor
            coll.objects.link(empty)
            return empty

        made = {index: new_landmark(index, shown, rest) for index, shown, rest in picked
                if index not in bound}
        added, skipped = len(made), len(picked) - len(made)
        note = f" ({skipped} vertices already had one)" if skipped else ""
        axis = obj.plastic_deform.symmetry_axis()
        if axis:
            mates, lonely = _mirror_partners(obj, bm, made, axis, new_landmark)
            added += mates
            if lonely:
                note += (f"; {len(lonely)} selected vertices have no mirror partner about "
                         f"{axis.upper()} (the mesh is not symmetric there): {list_some(lonely)}")
        self.report({'WARNING'} if axis and lonely else {'INFO'},
                    f"Added {added} landmarks to '{obj.name}'{note}.")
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
    """After editing the mesh, bind every landmark to the vertex nearest its old rest position"""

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
        _bind_nearest(obj, empties, [e.plastic_landmark.rest for e in empties])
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
    """Move landmark Empties back onto their vertex's rest position (all of them without a name)"""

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


CLASSES = (PLASTIC_DEFORM_OT_add_landmarks, PLASTIC_DEFORM_OT_bind_landmarks, PLASTIC_DEFORM_OT_rebind_landmarks,
           PLASTIC_DEFORM_OT_remove_landmark, PLASTIC_DEFORM_OT_reset_landmarks, PLASTIC_DEFORM_OT_solve,
           PLASTIC_DEFORM_OT_cancel)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
