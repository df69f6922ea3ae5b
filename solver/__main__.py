"""``python -m plastic_deform.solver``: see :mod:`plastic_deform.solver.cli`."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
