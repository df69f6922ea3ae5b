"""What differs between solver paths: sparse factor/solve and topology.

A backend has ``name``, ``factor(K) -> Factor`` (``Factor.solve(b)`` for (n,) or (n, k) right-hand
sides) and ``topology(triangles, n_vertices) -> Topology``, plus ``face_normals(x, faces)`` and
``double_areas(x, faces)``. Everything else is shared numpy code. The libigl path is
:mod:`.igl_backend`; :func:`get_backend` picks one by name.
"""

import os

import numpy as np

from .factorization import SingularMatrix, SuperLUFactor, cholmod_import_error
from .forms import face_normals as _face_normals
from .mesh import Topology

__all__ = ["BACKEND_ENV", "PythonBackend", "SingularMatrix", "cholmod_import_error",
           "get_backend", "igl_import_error"]

#: Environment variable that decides what ``"auto"`` means (``python``, ``igl`` or ``auto``);
#: the test suite runs on the igl path with ``PLASTIC_DEFORM_BACKEND=igl``.
BACKEND_ENV = "PLASTIC_DEFORM_BACKEND"


class PythonBackend:
    """numpy + scipy only: SuperLU in symmetric mode, numpy topology."""

    name = "python"

    def factor(self, K):
        return SuperLUFactor(K)

    def topology(self, triangles, n_vertices):
        return Topology(triangles, n_vertices)

    def face_normals(self, x, faces):
        """Area-weighted normals (m, 3), :func:`.forms.face_normals`."""
        return _face_normals(x, faces)

    def double_areas(self, x, faces):
        return np.linalg.norm(_face_normals(x, faces), axis=1)


def igl_import_error():
    """None when libigl imports, else the reason (a string) it does not."""
    try:
        import igl  # noqa: F401
    except Exception as exc:  # ImportError, or a broken binary wheel (OSError, ...)
        return f"libigl is not importable ({type(exc).__name__}: {exc}); pip install libigl"
    return None


def get_backend(name="auto"):
    """Backend by name: ``"python"``, ``"igl"`` or ``"auto"``.

    - ``"python"``: :class:`PythonBackend` (numpy topology, SciPy SuperLU).
    - ``"igl"``: :class:`~.igl_backend.IglBackend` with libigl everywhere, including the
      factorizations (Eigen SimplicialLLT, SparseLU for indefinite K, via
      ``min_quad_with_fixed``); ``ValueError`` (with the reason) when libigl does not import.
    - ``"auto"``: libigl topology, normals and metrics with the fastest factorization at hand:
      CHOLMOD (``"igl+cholmod"``) when cvxopt imports, else SuperLU (``"igl+superlu"``);
      :class:`PythonBackend` when libigl does not import.

    Why ``auto`` factors with CHOLMOD or SuperLU and not libigl (measurements in
    ``bench/results/backends.md``): libigl's ``min_quad_with_fixed_precompute`` holds the GIL for
    its whole duration and Eigen's simplicial Cholesky is no faster than SuperLU, while CHOLMOD's
    supernodal Cholesky is several times faster. CHOLMOD holds
    the GIL too, which is why the add-on solves in a child process. Indefinite K goes to SuperLU
    on every path.

    ``$PLASTIC_DEFORM_BACKEND`` (``python``/``igl``/``auto``) overrides what ``"auto"``
    resolves to (the test suite uses it); explicit names are never overridden.
    """
    if name == "auto":
        env = os.environ.get(BACKEND_ENV, "").strip().lower()
        if env and env != "auto":
            if env not in ("python", "igl"):
                raise ValueError(f"${BACKEND_ENV}={env!r}; expected 'auto', 'python' or 'igl'")
            return get_backend(env)
        if igl_import_error() is not None:
            return PythonBackend()
        from .igl_backend import IglBackend

        return IglBackend(factorization="scipy" if cholmod_import_error() else "cholmod")
    if name == "python":
        return PythonBackend()
    if name == "igl":
        reason = igl_import_error()
        if reason is not None:
            raise ValueError(f"backend 'igl' is not available: {reason}; use backend='python'")
        from .igl_backend import IglBackend

        return IglBackend(factorization="igl")
    raise ValueError(f"unknown backend {name!r}; expected 'auto', 'python' or 'igl'")
