"""Blender tests: run with the bpy module (pytest) or inside Blender (tests/run_blender.py).

Blender must not touch the user's config: BLENDER_USER_RESOURCES points to a temp dir before
bpy is imported. Each test starts from an empty scene with the add-on registered from the repo.
"""

import importlib.util
import os
import sys
import tempfile

import pytest

if "bpy" not in sys.modules:
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="plastic_deform_blender_")


def _solver_api():
    try:
        from plastic_deform.solver import solve  # noqa: F401
    except ImportError:
        return False
    return True


if "bpy" not in sys.modules and importlib.util.find_spec("bpy") is None:
    collect_ignore_glob = ["test_*.py"]  # no bpy module in this environment (e.g. the numpy 2 venv)
elif not _solver_api():
    collect_ignore_glob = ["test_*.py"]  # until solver/api.py lands: the add-on imports it
else:
    import bpy

    import plastic_deform
    from plastic_deform.operators import jobs

    @pytest.fixture(scope="session", autouse=True)
    def addon():
        plastic_deform.register()
        yield plastic_deform
        plastic_deform.unregister()

    @pytest.fixture(autouse=True)
    def scene(addon):
        bpy.ops.wm.read_homefile(use_empty=True)
        yield bpy.context.scene
        jobs.stop_all()
        if bpy.context.object is not None and bpy.context.object.mode != 'OBJECT':
            bpy.ops.object.mode_set(mode='OBJECT')
