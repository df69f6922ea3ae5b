"""Blender side of Plastic Deform: data translation (``data``), background jobs (``jobs``),
operators (``ops``, baking: ``bake``, what their modal runs share: ``common``) and the pipeline
API (``api``). The UI lives in ``ui/`` and only draws."""

from . import bake, jobs, live, ops, props


def register():
    props.register()
    ops.register()
    jobs.register()
    live.register()
    bake.register()


def unregister():
    bake.unregister()
    live.unregister()
    jobs.unregister()
    ops.unregister()
    props.unregister()
