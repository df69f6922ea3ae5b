"""Backend selection for the solver tests.

The whole suite runs on one solver path, chosen like the solver itself chooses it:
``Settings(backend="auto")`` and ``get_backend()`` resolve ``"auto"`` through
``$PLASTIC_DEFORM_BACKEND`` (``python`` | ``igl`` | ``auto``, see
:func:`plastic_deform.solver.backend.get_backend`)::

    PLASTIC_DEFORM_BACKEND=python pytest tests/solver   # numpy topology + SuperLU
    PLASTIC_DEFORM_BACKEND=igl    pytest tests/solver   # libigl everywhere (Eigen factorizations)
    pytest tests/solver                                 # auto: libigl topology + SuperLU

Tests that name a backend explicitly (``backend="python"``) keep it. When the igl path is asked
for but libigl does not import, every test is skipped with the import error as the reason.
"""

import os

import pytest

from plastic_deform.solver.backend import BACKEND_ENV, get_backend, igl_import_error


def _requested():
    return os.environ.get(BACKEND_ENV, "").strip().lower() or "auto"


def pytest_report_header(config):
    req = _requested()
    try:
        be = get_backend("auto")
        what = f"{be.name}" + (f" (libigl {be.version})" if hasattr(be, "version") else "")
    except ValueError as exc:
        what = f"unavailable: {exc}"
    return f"plastic_deform solver backend: ${BACKEND_ENV}={req!r} -> auto = {what}"


def pytest_collection_modifyitems(config, items):
    if _requested() == "igl":
        reason = igl_import_error()
        if reason is not None:
            skip = pytest.mark.skip(reason=f"{BACKEND_ENV}=igl but {reason}")
            for item in items:
                item.add_marker(skip)


@pytest.fixture
def solver_backend():
    """The backend ``"auto"`` resolves to in this run."""
    return get_backend("auto")
