"""The repository root loads as a Blender extension (``bl_ext.<repo>.plastic_deform``), solves
(synchronously, in a child process and in a thread, per its preference) and disables cleanly. Runs in a fresh bpy process: the extension repo must exist before
``import bpy``, and the test session already registered the add-on under ``plastic_deform``."""

import os
import subprocess
import sys
import textwrap

import bpy
import pytest

from bl_scripts import ADD_TWO_LANDMARKS
from bl_util import REPO

SCRIPT = textwrap.dedent("""
    import os, sys, tempfile
    home = tempfile.mkdtemp()
    os.environ["BLENDER_USER_RESOURCES"] = home
    os.makedirs(os.path.join(home, "extensions", "user_default"))
    os.symlink(sys.argv[1], os.path.join(home, "extensions", "user_default", "plastic_deform"))
    import bpy
    import bmesh  # only importable after bpy
    name = "bl_ext.user_default.plastic_deform"
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.preferences.addon_enable(module=name)  # FINISHED even on failure: check the prefs
    assert name in bpy.context.preferences.addons, "extension did not enable"
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3)
""") + ADD_TWO_LANDMARKS + textwrap.dedent("""\
    empty = next(o for o in bpy.data.objects if o.plastic_landmark.vertex == 0)
    empty.location.z += 0.3
    obj.plastic_deform.max_iters = 3
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.plastic_deform.solve() == {"FINISHED"}
    assert obj.data.shape_keys.key_blocks.get("Plastic Deform")
    # Background solves: in a child process that loads the solver under the extension's name
    # (its results unpickle as this process's classes), or in a thread if the preference says so.
    import time
    jobs, solver = sys.modules[name + ".operators.jobs"], sys.modules[name + ".solver"]
    prefs = bpy.context.preferences.addons[name].preferences
    for in_process in (True, False):
        prefs.solve_in_process = in_process
        job = jobs.start(obj)
        while not job.pump():
            time.sleep(0.01)
        assert job.in_process == in_process and job.state == "finished", job.message
        assert type(job.result) is solver.SolveResult and job.history
    bpy.ops.preferences.addon_disable(module=name)
    assert not hasattr(bpy.types, "PLASTIC_DEFORM_OT_solve")
    print("EXTENSION OK", flush=True)
    os._exit(0)  # the bpy 4.2 module segfaults at exit after add-ons registered callbacks
""")


@pytest.mark.skipif(bool(bpy.app.binary_path), reason="needs the bpy module (a subprocess of it)")
def test_enables_as_extension_and_solves():
    env = {k: v for k, v in os.environ.items() if k != "BLENDER_USER_RESOURCES"}
    run = subprocess.run([sys.executable, "-c", SCRIPT, str(REPO)], capture_output=True,
                         text=True, timeout=300, env=env)
    assert run.returncode == 0 and "EXTENSION OK" in run.stdout, run.stdout + run.stderr
