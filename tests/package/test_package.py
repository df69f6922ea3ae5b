"""The installable extension: build the linux-x64 zip with tools/build_extension.py (Blender's
extension CLI from the bpy wheel), check what is inside, validate it, install it into an empty
Blender user directory and solve through the installed module with the wheels of the running
Python (3.11 for bpy 4.2/5.0, 3.13 for bpy 5.2).

Only linux-x64 is built here (one ~150 MB zip; wheels cached in ``wheels/``, downloaded on the
first run). Without the bpy module the tests are skipped; without network and without cached
wheels the build is skipped with the reason.
"""

import importlib.util
import os
import subprocess
import sys
import textwrap
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tools"))
import build_extension  # noqa: E402
from bl_scripts import ADD_TWO_LANDMARKS  # noqa: E402  (tests/: on sys.path by tests/conftest.py)

needs_bpy = pytest.mark.skipif(importlib.util.find_spec("bpy") is None,
                               reason="needs the bpy module (extension CLI, install target)")

OFFLINE_HINTS = ("connection", "network", "name resolution", "temporary failure", "timed out",
                 "could not fetch", "proxy")


@pytest.fixture(scope="module")
def linux_zip(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    stage = tmp_path_factory.mktemp("stage") / "extension"
    try:
        built, notes = build_extension.build(["linux-x64"], out=out, stage_dir=stage,
                                             log=lambda _msg: None)
    except build_extension.BuildError as err:
        if any(h in str(err).lower() for h in OFFLINE_HINTS):
            pytest.skip(f"cannot download the wheels (offline?): {err}")
        raise
    assert not notes, notes  # scipy, libigl and cvxopt all exist for linux-x64
    (zip_path, wheels), = built
    return zip_path


def _manifest(zip_path):
    with zipfile.ZipFile(zip_path) as z:
        return tomllib.loads(z.read("blender_manifest.toml").decode("utf-8"))


def test_generated_manifest_keys_and_refuses_hand_written(tmp_path):
    src = REPO / "blender_manifest.toml"
    text = build_extension.generated_manifest(["scipy-1.14.1-cp311-cp311-win_amd64.whl"],
                                              ["windows-x64"], src)
    data = tomllib.loads(text)
    assert data["wheels"] == ["./wheels/scipy-1.14.1-cp311-cp311-win_amd64.whl"]
    assert data["platforms"] == ["windows-x64"]
    assert "blender_version_max" not in data  # one zip for every Blender from 4.2
    assert data["id"] == "plastic_deform" and "paths_exclude_pattern" in data["build"]
    assert "wheels" not in tomllib.loads(src.read_text(encoding="utf-8"))  # never by hand
    bad = tmp_path / "blender_manifest.toml"
    for line, match in (("wheels = []", "by hand"), ('blender_version_max = "5.1.0"', "serve")):
        bad.write_text(src.read_text(encoding="utf-8").replace("[build]", f"{line}\n[build]", 1))
        with pytest.raises(build_extension.BuildError, match=match):
            build_extension.generated_manifest([], ["linux-x64"], bad)


def test_pins_follow_the_requirements():
    pins = {python: build_extension.pins(python) for python in build_extension.PYTHONS}
    assert set(pins) == {"3.11", "3.13"}
    assert all(set(p) == {"scipy", "libigl", "cvxopt"} for p in pins.values())
    assert pins["3.11"]["scipy"].startswith("1.14.") and pins["3.13"]["scipy"].startswith("1.18.")


@pytest.mark.parametrize("wheel, pythons", [
    ("scipy-1.14.1-cp311-cp311-win_amd64.whl", {"3.11"}),
    ("scipy-1.18.1-cp313-cp313-win_amd64.whl", {"3.13"}),
    ("libigl-2.6.3-cp312-abi3-win_amd64.whl", {"3.12", "3.13"}),
    ("pkg-1.0-py3-none-any.whl", {"3.11", "3.12", "3.13"}),
])
def test_serves_the_pythons_blender_would_install_the_wheel_on(wheel, pythons):
    assert {p for p in ("3.11", "3.12", "3.13") if build_extension.serves(wheel, p)} == pythons


@needs_bpy
def test_zip_holds_the_addon_and_wheels_but_no_numpy_or_dev_files(linux_zip):
    with zipfile.ZipFile(linux_zip) as z:
        names = z.namelist()
    assert linux_zip.name == "plastic_deform-0.1.0-linux_x64.zip"
    for required in ("__init__.py", "blender_manifest.toml", "solver/__init__.py",
                     "operators/api.py", "operators/ops.py", "ui/__init__.py"):
        assert required in names
    wheels = sorted(n for n in names if n.endswith(".whl"))
    assert [w.split("/")[0] for w in wheels] == ["wheels"] * 6
    assert [os.path.basename(w).split("-")[:4] for w in wheels] == [  # Python 3.11 and 3.13
        ["cvxopt", "1.3.3", "cp311", "cp311"], ["cvxopt", "1.3.3", "cp313", "cp313"],
        ["libigl", "2.6.3", "cp311", "cp311"], ["libigl", "2.6.3", "cp312", "abi3"],
        ["scipy", "1.14.1", "cp311", "cp311"], ["scipy", "1.18.1", "cp313", "cp313"]]
    assert all("manylinux" in w for w in wheels)
    for n in names:
        top = n.split("/")[0]
        assert "numpy" not in n.lower(), n
        assert top not in ("tests", "bench", "tools", "docs", "requirements", "Makefile",
                           "out", "build", "dist") and not top.startswith("."), n
        assert "__pycache__" not in n and not n.endswith(".pyc"), n
    generated = _manifest(linux_zip)["build"]["generated"]
    assert generated["platforms"] == ["linux-x64"]
    assert sorted(generated["wheels"]) == [f"./{w}" for w in wheels]


@needs_bpy
def test_blender_validate_passes(linux_zip):
    code, text = build_extension.blender_ext("validate", str(linux_zip))
    assert code == 0, text


INSTALL = textwrap.dedent("""
    import importlib, importlib.machinery, os, sys, tempfile
    zip_path, scipy_version = sys.argv[1:3]
    home = tempfile.mkdtemp(prefix="plastic_deform_install_")
    os.environ["BLENDER_USER_RESOURCES"] = home

    class InstalledOnly:
        # scipy, igl and cvxopt must come from the wheels the extension installed, not the venv.
        def find_spec(self, name, path=None, target=None):
            if path is None and name in ("scipy", "igl", "cvxopt"):
                local = [p for p in sys.path if p.startswith(home)]
                spec = importlib.machinery.PathFinder.find_spec(name, local)
                if spec is None:
                    raise ModuleNotFoundError(f"{name} is not installed in {home}", name=name)
                return spec
            return None

    sys.meta_path.insert(0, InstalledOnly())
    import bpy
    import bmesh
    name = "bl_ext.user_default.plastic_deform"
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                             enable_on_install=True)  # FINISHED even on failure
    assert name in bpy.context.preferences.addons, "the extension did not install and enable"
    api = importlib.import_module(name + ".operators.api")
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2)
""") + ADD_TWO_LANDMARKS + textwrap.dedent("""\
    empties = {o.plastic_landmark.vertex: o for o in bpy.data.objects if o.type == "EMPTY"}
    empties[1].plastic_landmark.anchor = True
    empties[0].location.z += 0.3
    result = api.solve(obj, max_iters=5)
    assert obj.data.shape_keys.key_blocks.get("Plastic Deform") is not None
    import scipy, igl, cvxopt
    for mod in (scipy, igl, cvxopt):
        assert mod.__file__.startswith(home), mod.__file__
    assert scipy.__version__ == scipy_version, (scipy.__version__, scipy_version)
    assert result.backend == "igl+cholmod", result.backend
    print(f"INSTALL OK {result.landmark_error_diag100:.3g} backend={result.backend} "
          f"scipy={scipy.__version__}", flush=True)
    os._exit(0)  # the bpy 4.2 module segfaults at exit after add-ons registered callbacks
""")


@needs_bpy
def test_installs_into_an_empty_blender_and_solves(linux_zip):
    """Blender installs this Python's wheels of the two: its scipy pin, libigl and CHOLMOD."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("BLENDER_USER_RESOURCES", "PYTHONPATH", "PLASTIC_DEFORM_BACKEND")}
    python = "{}.{}".format(*sys.version_info[:2])
    scipy_version = build_extension.pins(python)["scipy"]
    run = subprocess.run([sys.executable, "-c", INSTALL, str(linux_zip), scipy_version],
                         capture_output=True, text=True, timeout=300, env=env,
                         cwd=str(linux_zip.parent))
    assert run.returncode == 0 and "INSTALL OK" in run.stdout, run.stdout + run.stderr
