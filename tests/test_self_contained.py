"""The suite needs nothing beside the repository."""

import os
import sys

import pytest

from repo_paths import MESHES, REPO_ROOT, guarded, outside_repo

sys.path.insert(0, str(REPO_ROOT))   # `import bench`


def test_outside_repo_rule(tmp_path):
    root = tmp_path / "clone"
    assert outside_repo(tmp_path / "sibling" / "data" / "bunny.off", root, allowed=())
    assert outside_repo(tmp_path / "clone-other" / "x", root, allowed=())  # a prefix is not the folder
    assert not outside_repo(root / "data" / "meshes" / "bunny.off", root, allowed=())
    assert not outside_repo(tmp_path.parent / "elsewhere", root, allowed=())  # not beside the clone
    assert not outside_repo(tmp_path / "python" / "os.py", root, allowed=(str(tmp_path / "python"),))
    # a clone inside an allowed place (the temporary folder): its siblings are still beside it
    assert outside_repo(tmp_path / "sibling" / "x", root, allowed=(str(tmp_path.parent),))
    assert not outside_repo(tmp_path.parent / "pytest-of-me" / "x", root, allowed=(str(tmp_path.parent),))
    # a clone directly in an allowed place: nothing to tell apart
    assert not guarded(root, allowed=(str(tmp_path),)) and guarded(root, allowed=())


@pytest.mark.skipif(not guarded(REPO_ROOT), reason="the repository sits directly in the temporary folder")
def test_guard_catches_a_read_beside_the_repo():
    import repo_paths

    repo_paths.reads_outside.clear()
    try:
        open(os.path.join(os.path.dirname(REPO_ROOT), "no-such-sibling", "x.off"))
    except OSError:
        pass
    caught, repo_paths.reads_outside[:] = list(repo_paths.reads_outside), []
    assert caught and caught[0].endswith("x.off")


def test_bench_meshes_are_in_the_repo():
    from bench import cases

    assert cases.mesh_dir() == MESHES
    for name in ("botsch_sorkine_2008/cylinder.off", "libigl_tutorial_data/bunny.off",
                 "libigl_tutorial_data/armadillo.obj", "smgp_course/woody-hi.off",
                 "common_3d_test_models/beetle.obj", "suzanne.obj", "SOURCES.md"):
        assert (MESHES / name).is_file(), name
