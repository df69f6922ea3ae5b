"""Where the repository and its test meshes are, and what counts as a file outside it."""

import os
import sys
import sysconfig
import tempfile
from pathlib import Path


def _repo_root():
    here = Path(__file__).resolve().parent
    for d in (here, *here.parents):
        if (d / "blender_manifest.toml").is_file():
            return d
    return here.parent


REPO_ROOT = _repo_root()
MESHES = REPO_ROOT / "data" / "meshes"


_PYTHON_PLACES = tuple({os.path.abspath(a) for a in (sys.prefix, sys.base_prefix, sys.exec_prefix,
                                                     tempfile.gettempdir(),
                                                     *sysconfig.get_paths().values())})


def _within(p, a):
    return p == a or p.startswith(a + os.sep)


def outside_repo(path, root, allowed=_PYTHON_PLACES):
    """True when ``path`` lies beside ``root`` (under ``root.parent`` but not under ``root``),
    other than in places every Python process reads (the interpreter, site-packages, the
    temporary folder). A place that holds the repository's own folder (a clone in the
    temporary folder) allows nothing beside it; only a repository directly in such a place
    has nothing to tell apart (see :func:`guarded`)."""
    p = os.path.abspath(os.fspath(path))
    root = os.path.abspath(os.fspath(root))
    parent = os.path.dirname(root)
    if not p.startswith(parent + os.sep) or _within(p, root):   # listing the parent itself is fine
        return False
    return not any(_within(p, a) for a in allowed if not _within(parent, a) or parent == a)


def guarded(root, allowed=_PYTHON_PLACES):
    """Whether :func:`outside_repo` can see reads beside ``root`` at all: not when the
    repository sits directly in an allowed place (e.g. ``/tmp/<clone>``), where the tests' own
    temporary files are beside it too."""
    parent = os.path.dirname(os.path.abspath(os.fspath(root)))
    return parent not in allowed


#: Paths beside the repository opened since the last check (filled by :func:`audit`).
reads_outside = []


def audit(event, args):
    """``sys.addaudithook`` hook that records opens and listings beside the repository."""
    if event in ("open", "os.listdir", "os.scandir") and args and isinstance(args[0], (str, os.PathLike)):
        if outside_repo(args[0], REPO_ROOT):
            reads_outside.append(os.fspath(args[0]))
