"""Blender side of Plastic Deform: data translation (``data``), stored settings (``props``,
``prefs``), background jobs (``jobs``), Live (``live``), operators (``ops``, baking: ``bake``,
what their modal runs share: ``common``), the pipeline API (``api``), the runtime state of each
object (``state``) and the application handlers (``handlers``). The UI lives in ``ui/`` and only
draws."""

from . import bake, handlers, ops, prefs, props


def register():
    prefs.register()
    props.register()
    ops.register()
    bake.register()
    handlers.register()


def unregister():
    handlers.unregister()
    bake.unregister()
    ops.unregister()
    props.unregister()
    prefs.unregister()
