"""The add-on preferences (Edit > Preferences > Add-ons > Plastic Deform)."""

import bpy
from bpy.props import BoolProperty


class Preferences(bpy.types.AddonPreferences):
    bl_idname = __package__.rpartition(".")[0]  # the extension's package

    solve_in_process: BoolProperty(
        name="Solve in a Separate Process", default=True,
        description="Run each background solve in its own Python process: the interface never "
        "stutters and Cancel takes at most a quarter second. Off: solve in a thread of Blender "
        "(the first solve of a mesh starts about 0.25 s sooner, but large meshes can freeze the "
        "interface for a moment)")

    def draw(self, _context):
        self.layout.prop(self, "solve_in_process")


def preferences():
    """The add-on preferences, or None when registered without the add-on system (scripts)."""
    addon = bpy.context.preferences.addons.get(Preferences.bl_idname)
    return addon.preferences if addon is not None else None


def register():
    bpy.utils.register_class(Preferences)


def unregister():
    bpy.utils.unregister_class(Preferences)
