"""Shared test fixtures.

The shared data folder (``shared/data/meshes``) is not part of the repository: on this machine and
in CI it sits *beside* the repository checkout (``<repo root>/../shared``), wherever the checkout
is. The repository root is the directory holding ``blender_manifest.toml`` or ``Makefile``.
"""

from pathlib import Path

import pytest


def _repo_root():
    here = Path(__file__).resolve().parent
    for d in (here, *here.parents):
        if (d / "blender_manifest.toml").is_file() or (d / "Makefile").is_file():
            return d
    return here.parent


REPO_ROOT = _repo_root()
SHARED_MESHES = REPO_ROOT.parent / "shared" / "data" / "meshes"


@pytest.fixture(scope="session")
def repo_root():
    return REPO_ROOT


@pytest.fixture(scope="session")
def shared_meshes():
    """``<repo root>/../shared/data/meshes`` (skips the test when it is absent)."""
    if not (SHARED_MESHES / "SOURCES.md").is_file():
        pytest.skip(f"shared test meshes not found at {SHARED_MESHES} (expected beside the repository)")
    return SHARED_MESHES
