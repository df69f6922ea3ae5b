"""tools/demo.py (``make demo``): a short run (one iteration, no render) in a fresh bpy process
that goes through the add-on's operators and saves the .blend."""

import os
import subprocess
import sys

import bpy
import pytest

from bl_util import REPO


@pytest.mark.skipif(bool(bpy.app.binary_path), reason="needs the bpy module (a subprocess of it)")
def test_demo_runs_through_the_operators_and_saves(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "BLENDER_USER_RESOURCES"}
    run = subprocess.run([sys.executable, str(REPO / "tools" / "demo.py"), "--out", str(tmp_path),
                          "--no-render", "--max-iters", "1"],
                         capture_output=True, text=True, timeout=300, env=env)
    out = run.stdout + run.stderr
    assert run.returncode == 0, out
    assert "Added 3 landmarks" in out and "iteration 0:" in out and "iteration 1:" in out, out
    assert (tmp_path / "demo.blend").is_file() and not (tmp_path / "demo.png").exists()
