"""Blender side of Plastic Deform: data translation (``data``), background jobs (``jobs``),
operators (``ops``) and the pipeline API (``api``). The UI lives in ``ui/`` and only draws."""

from . import jobs, live, ops, props


def register():
    props.register()
    ops.register()
    jobs.register()
    live.register()


def unregister():
    live.unregister()
    jobs.unregister()
    ops.unregister()
    props.unregister()
