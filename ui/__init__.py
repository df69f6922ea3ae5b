"""Sidebar panel View3D > Sidebar > Plastic. Drawing only: all actions are operators."""

import bpy

from ..operators import data, props
from . import overlay
from ..operators.state import session


class PLASTIC_DEFORM_UL_landmarks(bpy.types.UIList):
    """Landmark Empties of the mesh shown in the panel (filtered from bpy.data.objects, so the
    binding on each Empty is the only source of truth)."""

    def draw_item(self, context, layout, _data, item, _icon, _active_data, _active_prop, _index):
        lm = item.plastic_landmark
        row = layout.row(align=True)
        row.label(text=item.name, icon='PINNED' if lm.anchor else 'EMPTY_DATA')
        row.label(text=f"f{lm.face}" if lm.face >= 0 else f"v{lm.vertex}")
        row.prop(lm, "anchor", text="", icon='LOCKED' if lm.anchor else 'UNLOCKED', emboss=False)
        sub = row.row(align=True)
        sub.active = not lm.anchor
        sub.prop(lm, "weight", text="")
        row.operator("plastic_deform.reset_landmarks", text="", icon='LOOP_BACK').name = item.name
        row.operator("plastic_deform.remove_landmark", text="", icon='X').name = item.name

    def filter_items(self, context, _data, prop):
        mesh = data.mesh_for(context)
        flag = self.bitflag_filter_item
        return [flag if o.type == 'EMPTY' and o.plastic_landmark.target == mesh else 0
                for o in getattr(_data, prop)], []


class _Panel:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Plastic"

    @classmethod
    def poll(cls, context):
        return data.mesh_for(context) is not None


class PLASTIC_DEFORM_PT_main(_Panel, bpy.types.Panel):
    bl_label = "Plastic Deform"

    @classmethod
    def poll(cls, context):
        return True

    def draw(self, context):
        layout = self.layout
        obj = data.mesh_for(context)
        if obj is None:
            layout.label(text="Select a mesh object", icon='INFO')
            return
        s = obj.plastic_deform
        layout.label(text=obj.name, icon='MESH_DATA')
        row = layout.row(align=True)
        row.operator("plastic_deform.add_landmarks", icon='EMPTY_DATA')
        row.operator("plastic_deform.add_landmarks", text="Add Anchors", icon='PINNED').anchor = True
        layout.operator("plastic_deform.add_landmark_at_cursor", icon='PIVOT_CURSOR')
        layout.template_list("PLASTIC_DEFORM_UL_landmarks", "", bpy.data, "objects", s, "active_index", rows=4)
        row = layout.row(align=True)
        row.operator("plastic_deform.reset_landmarks", text="Reset All", icon='LOOP_BACK').name = ""
        row.operator("plastic_deform.rebind_landmarks", icon='FILE_REFRESH')
        layout.operator("plastic_deform.bind_landmarks", icon='LINKED')
        layout.prop_search(s, "anchor_group", obj, "vertex_groups", text="Anchors")
        layout.row().prop(s, "mode", expand=True)
        layout.prop(s, "falloff")
        row = layout.row()
        row.prop(s, "symmetry")
        axis = s.symmetry_axis()
        if s.symmetry == 'MESH':
            row.label(text=axis.upper() if axis else "Off")
        layout.prop_search(s, "protect_group", obj, "vertex_groups", text="Protect")
        self.draw_solve(layout, obj)

    def draw_solve(self, layout, obj):
        rec = session.of(obj)
        job = rec.job
        row = layout.row(align=True)
        if job is None:
            row.operator("plastic_deform.solve", icon='PLAY')
        row.prop(obj.plastic_deform, "live", toggle=True, icon='REC')
        if rec.bake is not None:
            _draw_bake(layout, rec.bake)
        elif job is None:
            row = layout.row(align=True)
            row.operator("plastic_deform.bake_shape_key", icon='SHAPEKEY_DATA')
            row.operator("plastic_deform.bake_animation", icon='RENDER_ANIMATION')
        if job is None:
            level, message = rec.message
            if message:
                box = layout.box()
                box.alert = level == 'ERROR'
                for line in _wrap(message, 48):
                    box.label(text=line)
            return
        box = layout.box()
        cap = job.problem.settings.max_iters
        it = job.history[-1] if job.history else None  # index 0 is the starting state
        box.progress(factor=min(it["index"] / cap, 1.0) if it else 0.0, type='BAR',
                     text=f"Iteration {it['index']} / {cap}" if it else "Starting...")
        if it:
            box.label(text=f"Objective {it['objective']:.5g}")
            box.label(text=f"Landmark error {job.problem.error_text(it['landmark_rms'])}")
        box.label(text=f"Elapsed {job.elapsed():.1f} s")
        if job.cancel.is_set():  # the solver stops at its next check (can take seconds)
            box.label(text="Cancelling...", icon='CANCEL')
        else:
            box.operator("plastic_deform.cancel", icon='CANCEL')


class PLASTIC_DEFORM_PT_settings(_Panel, bpy.types.Panel):
    bl_label = "Settings"
    bl_parent_id = "PLASTIC_DEFORM_PT_main"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        s = data.mesh_for(context).plastic_deform
        for name in props.PANEL_FIELDS:
            row = layout.row()
            row.active = name != "beta" or s.custom_bias
            row.prop(s, name)
        layout.separator()
        layout.prop(s, "key_name")
        layout.prop(s, "new_key")
        layout.prop(s, "warm_start")


def _draw_bake(layout, baking):
    """Bake Animation progress (the frame's solve is drawn below it like any solve)."""
    n = len(baking.frames)
    layout.box().progress(factor=baking.index / n, type='BAR',
                          text=f"Baking frame {baking.current()} ({baking.index + 1} of {n})")


def _wrap(text, width):
    lines, line = [], ""
    for word in text.split():
        if line and len(line) + len(word) + 1 > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}".strip()
    return lines + [line] if line else lines


CLASSES = (PLASTIC_DEFORM_UL_landmarks, PLASTIC_DEFORM_PT_main, PLASTIC_DEFORM_PT_settings)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    overlay.register()


def unregister():
    overlay.unregister()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
