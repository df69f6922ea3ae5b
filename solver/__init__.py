"""Plastic Deform solver: *Large-Strain Surface Modeling using Plasticity* in numpy + scipy.

Never imports bpy. Modules follow the paper: ``forms`` (fundamental forms, Sec. 3.2.1),
``plasticity`` (plastic forms from p, Sec. 3.2.2), ``material`` (St.Venant–Kirchhoff shell,
Eq. 13), ``shell`` (assembled energy and derivatives), ``equilibrium`` (Eq. 16), ``laplacian``
(Sec. 4.3), ``gauss_newton`` (the outer loop, Sec. 4.2) with ``step_control`` (its LM step and
trust region), ``continuation`` and ``warm_start``; ``reuse`` (what survives between solves),
``backend`` (what differs between solver paths) over ``factorization``, ``mesh`` (input,
topology, validation) and ``api`` (:func:`solve`).
"""

from .api import PlasticState, Settings, SolveResult, solve
from .errors import (DegenerateError, LandmarkError, MeshError, NonManifoldError, OrientationError,
                     SolverError)
from .gauss_newton import Iteration

__all__ = ["solve", "Settings", "SolveResult", "PlasticState", "Iteration",
           "SolverError", "MeshError", "NonManifoldError", "OrientationError", "DegenerateError",
           "LandmarkError"]
