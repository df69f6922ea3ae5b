"""tools/demo.py (``make demo``): its OFF reader, and a short run (one iteration, no render) in
a fresh bpy process that goes through the add-on's operators and saves the .blend."""

import importlib.util
import os
import subprocess
import sys

import bpy
import numpy as np
import pytest

from bl_util import REPO


def _demo_module():
    spec = importlib.util.spec_from_file_location("plastic_deform_demo", REPO / "tools" / "demo.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_off_reader_matches_the_solver_reader():
    from plastic_deform.solver.mesh import read_mesh

    demo = _demo_module()
    verts, faces = demo.read_off(demo.MESH)
    ref_v, ref_f = read_mesh(demo.MESH)
    assert np.allclose(verts, ref_v) and np.array_equal(np.array(faces), np.asarray(ref_f))


def test_off_reader_comments_and_polygons(tmp_path):
    path = tmp_path / "quad.off"
    path.write_text("OFF # a quad and a triangle\n5 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n"
                    "0.5 0.5 1  # apex\n4 0 1 2 3\n3 0 1 4\n")
    verts, faces = _demo_module().read_off(str(path))
    assert verts.shape == (5, 3) and faces == [[0, 1, 2, 3], [0, 1, 4]]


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
