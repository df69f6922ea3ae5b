"""Plastic Deform: large-strain surface modeling with plasticity (Wen, Wang, Barbič), as a Blender extension.

This file only registers the add-on; the solver (``solver/``) is a plain numpy/scipy package
that never imports bpy, so ``import plastic_deform.solver`` works outside Blender.
"""


def register():
    from . import operators, ui

    operators.register()
    ui.register()


def unregister():
    from . import operators, ui

    ui.unregister()
    operators.unregister()
