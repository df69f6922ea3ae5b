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


if "bpy" not in sys.modules and importlib.util.find_spec("bpy") is None:
    collect_ignore_glob = ["test_*.py"]  # no bpy module in this environment (e.g. the numpy 2 venv)
else:
    import threading
    import time

    import bpy
    import numpy as np

    import plastic_deform
    from plastic_deform import solver
    from plastic_deform.operators import jobs

    _status = {}

    def pytest_sessionfinish(session, exitstatus):
        _status["code"] = int(exitstatus)

    @pytest.hookimpl(trylast=True)
    def pytest_unconfigure(config):
        """The bpy 4.2 module segfaults in its C++ exit destructors once an add-on has
        registered Python callbacks (Blender issues #131922, #148959; fixed in 5.0), turning a
        green run into exit code 139. Leave with pytest's own status before those run."""
        if "code" in _status and not bpy.app.binary_path:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(_status["code"])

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

    @pytest.fixture
    def gated(monkeypatch):
        """A stand-in solve that reports iteration 0, then waits for cancel: for the threading,
        queue and cancel mechanics only (so jobs solve in their worker thread, not a child
        process). Returns the threads it ran on."""
        calls = []
        monkeypatch.setattr(jobs, "use_process", lambda: False)

        def solve(vertices, triangles, landmarks, targets, fixed=(), settings=None, *,
                  progress=None, cancel=None, warm_start=None, weights=None, protect=None):
            calls.append(threading.current_thread())
            it = solver.Iteration(0, 1.0, 0.1, 0.1, 0.0, 0.0)
            progress(it, vertices)
            while not cancel.is_set():
                time.sleep(0.001)
            return solver.SolveResult(np.array(vertices), solver.PlasticState.identity(len(triangles)),
                                      [it], False, True, "cancelled", [], 1.0, 0.0, "python",
                                      settings, {})

        monkeypatch.setattr(solver, "solve", solve)
        return calls
