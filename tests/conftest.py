"""Shared test fixtures, and a guard that keeps the test suite inside the repository.

The meshes the tests read live in ``data/meshes`` (with their sources in ``SOURCES.md``). A test
that opens a file in a folder *beside* the repository (``<repo>/../anything``) fails: a user's
clone has nothing beside it.
"""

import sys

import pytest

from repo_paths import MESHES, REPO_ROOT, audit, reads_outside


sys.addaudithook(audit)


@pytest.fixture(autouse=True)
def _stays_in_repo():
    """Fail the test that read a file outside the repository."""
    reads_outside.clear()
    yield
    found, reads_outside[:] = list(reads_outside), []
    assert not found, f"test read files outside the repository {REPO_ROOT}: {found[:3]}"


@pytest.fixture(scope="session")
def repo_root():
    return REPO_ROOT


@pytest.fixture(scope="session")
def meshes():
    """``<repo>/data/meshes``: the public meshes of the tests and the benchmark."""
    return MESHES
