"""Run tests/blender inside a real Blender (4.2+):

    blender -b --factory-startup --python tests/run_blender.py -- [pytest arguments]

Blender's bundled Python has no pytest or scipy: point PLASTIC_DEFORM_SITE at a site-packages
that has them for Python 3.11 (e.g. .venv/lib/python3.11/site-packages). It is appended to
sys.path, so Blender's own numpy and bpy win. See docs/blender-tests.md.
"""

import os
import sys
import tempfile

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main():
    # The repository root is the package: import it as `plastic_deform` via a symlink farm.
    farm = tempfile.mkdtemp(prefix="plastic_deform_path_")
    os.symlink(REPO, os.path.join(farm, "plastic_deform"))
    sys.path.insert(0, farm)
    site = os.environ.get("PLASTIC_DEFORM_SITE")
    if site:
        sys.path.append(site)
    import pytest

    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    return pytest.main(["-q", "-p", "no:cacheprovider", "--rootdir", REPO,
                        os.path.join(REPO, "tests", "blender"), *args])


if __name__ == "__main__":
    sys.exit(main())
