"""Peer deformation methods on a :class:`bench.cases.Case` (same mesh, handles, targets, anchors).

Every peer takes ``case`` (vertices (n, 3), triangles (m, 3), landmarks (k,) with targets (k, 3),
fixed (f,) anchors held at rest) and a config dict, and returns a :class:`PeerRun`: deformed
vertices (n, 3), seconds (setup + solve, what a user waits for), iterations and whether it
converged. ``VARIANTS`` lists the configs the benchmark sweeps per method; ``available()`` says
which methods can run here (and why not). Metrics are computed by the caller with
``bench.metrics`` (the same functions as for our method).

- ``arap``: libigl ``arap_precomputation`` / ``arap_solve`` (spokes-and-rims energy, Sorkine &
  Alexa 2007), handles and anchors as hard constraints, one local/global iteration per call until
  no vertex moves more than ``tol`` x diag in an iteration (or ``max_iters``).
- ``laplacian``: Blender's Laplacian Deform modifier through the ``bpy`` module, headless:
  anchors + handles in the modifier's anchor vertex group, bound at rest with
  ``object.laplaciandeform_bind`` (``temp_override``), then the handle vertices are moved to
  their targets in the mesh (the modifier's input, as a hook would move them) and the evaluated
  mesh is read. ``repeat`` = the modifier's Repeat (rotation-estimation iterations). Its anchors
  are soft (least squares), so handles need not reach their targets exactly.
- ``shapeop``: ShapeOp (Deuss et al. 2015) through PyPI ``compas-shapeop``'s compiled
  ``SolverWrapper`` (its Python layer needs ``compas``, which we do not install): closeness
  constraints of weight ``gamma`` on anchors (at rest) and handles (at targets), plus either a
  per-triangle similarity constraint (rotation + uniform scale, weight 1) or an edge-strain
  constraint per edge (length ratio in [1, 1], weight 1), plus a bending constraint per interior
  edge that is not flat at rest (weight 1; ShapeOp returns NaN for flat stencils) -- the paper's Fig. 8 / 16 setups, gamma swept as in Fig. 16 (1e2, 1e4, 1e6).
  Iterated in chunks until no vertex moves more than ``tol`` x diag per chunk (or ``max_iters``).
- ``elastic``: direct elastic simulation with our own thin shell at the identity plastic state
  (no plasticity), landmarks as a penalty, bending stiffness ratio ``gamma`` 1 and 1e3 (Fig. 9g/h).
"""

import time
from dataclasses import dataclass

import numpy as np

__all__ = ["PeerRun", "VARIANTS", "available", "run_peer", "arap", "laplacian", "shapeop",
           "elastic", "interior_edge_quads"]


@dataclass
class PeerRun:
    vertices: np.ndarray      # (n, 3) deformed positions
    seconds: float            # setup + solve wall time
    iterations: int           # solver iterations (peer-specific meaning, see the method's doc)
    converged: bool           # stopping test met before the iteration cap
    notes: str = ""           # what the method had to leave out or work around


def _diag(x):
    return float(np.linalg.norm(x.max(0) - x.min(0)))


def _constraints(case):
    """Hard-constraint set: ``b`` (f + k,) int = anchors then handles, ``bc`` (f + k, 3) their
    positions (rest for anchors, targets for handles)."""
    b = np.concatenate([case.fixed, case.landmarks]).astype(np.int64)
    bc = np.concatenate([case.vertices[case.fixed], case.targets]).reshape(-1, 3)
    return b, bc


# -------------------------------------------------------------------------------------------
# libigl ARAP
# -------------------------------------------------------------------------------------------

def arap(case, tol=1e-6, max_iters=1000):
    """libigl ARAP with anchors + handles as hard constraints, started from the rest mesh with
    the constrained vertices placed; one local/global iteration per ``arap_solve`` call, stop
    when ``max_i |U_new,i - U_i| < tol * diag(rest)``."""
    import igl

    t0 = time.perf_counter()
    V, F = case.vertices, case.triangles
    b, bc = _constraints(case)
    data = igl.ARAPData()
    data.max_iter = 1
    igl.arap_precomputation(V, F, 3, b.astype(np.int32), data)
    U = V.copy()
    U[b] = bc
    eps = tol * _diag(V)
    converged, it = False, 0
    for it in range(1, max_iters + 1):
        U_new = igl.arap_solve(bc, data, U)
        step = float(np.abs(U_new - U).max())
        U = U_new
        if step < eps:
            converged = True
            break
    return PeerRun(U, time.perf_counter() - t0, it, converged)


# -------------------------------------------------------------------------------------------
# Blender Laplacian Deform (bpy module)
# -------------------------------------------------------------------------------------------

def _bpy_object(bpy, V, F, group):
    """A new mesh object linked to the scene with vertex group ``anchors`` = ``group``."""
    me = bpy.data.meshes.new("bench")
    me.from_pydata(V.tolist(), [], F.tolist())
    me.update()
    ob = bpy.data.objects.new("bench", me)
    bpy.context.scene.collection.objects.link(ob)
    ob.vertex_groups.new(name="anchors").add([int(i) for i in group], 1.0, "REPLACE")
    return ob


def laplacian(case, repeat=1):
    """Blender's Laplacian Deform: bind at rest, move the handles in the input mesh, evaluate.
    ``iterations`` reports the modifier's Repeat; ``converged`` is True (a direct solve)."""
    import bpy

    t0 = time.perf_counter()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    V, F = case.vertices, case.triangles
    b, bc = _constraints(case)
    ob = _bpy_object(bpy, V, F, b)
    md = ob.modifiers.new("laplacian", "LAPLACIANDEFORM")
    md.vertex_group = "anchors"
    md.iterations = int(repeat)
    with bpy.context.temp_override(object=ob, active_object=ob, selected_objects=[ob]):
        res = bpy.ops.object.laplaciandeform_bind(modifier=md.name)
    if "FINISHED" not in res or not md.is_bind:
        raise RuntimeError(f"laplaciandeform_bind returned {res}")
    co = V.copy()
    co[b] = bc
    ob.data.vertices.foreach_set("co", co.ravel())
    ob.data.update()
    ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
    me = ev.to_mesh()
    out = np.empty(3 * len(me.vertices))
    me.vertices.foreach_get("co", out)
    ev.to_mesh_clear()
    return PeerRun(out.reshape(-1, 3), time.perf_counter() - t0, int(repeat), True)


# -------------------------------------------------------------------------------------------
# ShapeOp (compas-shapeop)
# -------------------------------------------------------------------------------------------

def interior_edge_quads(triangles):
    """Bending stencils ``(q, 4)`` int in ShapeOp's order ``[c, a, b, d]``: interior edge (a, b)
    shared by triangles (a, b, c) and (b, a, d) (consistently oriented mesh)."""
    t = np.asarray(triangles, dtype=np.int64)
    a = t.ravel()
    b = np.roll(t, -1, axis=1).ravel()
    c = np.roll(t, -2, axis=1).ravel()
    n = int(t.max()) + 1
    key = a * n + b
    rev = dict(zip((b * n + a).tolist(), c.tolist()))    # directed edge (a, b) <- (b, a)'s apex
    d = np.array([rev.get(k, -1) for k in key.tolist()])
    keep = (d >= 0) & (a < b)
    return np.stack([c[keep], a[keep], b[keep], d[keep]], axis=1)


def _curved(V, quads, tol=1e-9):
    """(q,) bool: stencil [c, a, b, d] is not flat at rest, ``|det(a-c, b-c, d-c)| >
    tol * L^3`` (L = mean |b - a|). ShapeOp's bending constraint divides by the rest curvature of
    the stencil, so flat ones give NaN."""
    c, a, b, d = (V[quads[:, i]] for i in range(4))
    vol = np.abs(np.einsum("ij,ij->i", a - c, np.cross(b - c, d - c)))
    L = float(np.linalg.norm(b - a, axis=1).mean())
    return vol > tol * L ** 3


def shapeop(case, gamma=1e4, shape="similarity", tol=1e-6, max_iters=1000, chunk=50):
    """ShapeOp static solve: closeness (weight ``gamma``) on anchors and handles, ``shape`` =
    "similarity" (per triangle) or "strain" (per edge), bending per interior edge. Runs
    ``chunk`` iterations at a time until a chunk moves no vertex more than ``tol`` x diag."""
    from compas_shapeop._shapeop import SolverWrapper

    t0 = time.perf_counter()
    V, F = case.vertices, case.triangles
    s = SolverWrapper()
    s.set_points(np.asfortranarray(V.T))
    for v in case.fixed:
        s.add_closeness_constraint(int(v), float(gamma))
    for v, p in zip(case.landmarks, case.targets):
        s.add_closeness_constraint_with_position(int(v), float(gamma), *map(float, p))
    if shape == "similarity":
        for f in F.tolist():
            s.add_similarity_constraint(f, 1.0, True, True, True)
    elif shape == "strain":
        E = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), 1), axis=0)
        for i, j in E.tolist():
            s.add_edge_strain_constraint(i, j, 1.0, 1.0, 1.0)
    else:
        raise ValueError(f"unknown shape constraint {shape!r}")
    quads = interior_edge_quads(F)
    curved = _curved(V, quads)
    for q in quads[curved].tolist():
        s.add_bending_constraint(q, 1.0, 1.0, 1.0)
    notes = "" if curved.all() else (f"{int((~curved).sum())} of {len(quads)} bending stencils "
                                     "flat at rest left out (ShapeOp gives NaN for them)")
    if not s.initialize(False, 1.0, 1.0, 1.0):
        raise RuntimeError("ShapeOp initialize failed")
    P = V.copy()
    eps = tol * _diag(V)
    converged, it = False, 0
    while it < max_iters:
        s.solve(chunk)
        it += chunk
        P_new = np.array(s.get_points()).T
        step = float(np.abs(P_new - P).max())
        P = P_new
        if step < eps:
            converged = True
            break
    return PeerRun(P, time.perf_counter() - t0, it, converged, notes)


# -------------------------------------------------------------------------------------------
# Direct elastic simulation (plasticity off, landmarks as a penalty; paper Fig. 9g)
# -------------------------------------------------------------------------------------------

def _no_flip(x_new, x_old, faces):
    """True if no triangle flips (normal reverses) or shrinks below 1e-3 of its area."""
    def normals(x):
        return np.cross(x[faces[:, 1]] - x[faces[:, 0]], x[faces[:, 2]] - x[faces[:, 0]])
    N1, N0 = normals(x_new), normals(x_old)
    ratio = np.linalg.norm(N1, axis=1) / np.linalg.norm(N0, axis=1)
    return bool(np.all((N1 * N0).sum(1) > 0) and np.all(ratio > 1e-3))


def elastic(case, gamma=1.0, weight=1e4, thickness=0.01, poisson=0.3, max_iters=200,
            max_move=0.05):
    """Our shell (``plastic_deform.solver.shell``, StVK on the fundamental forms, Young's
    modulus 1) at the identity plastic state, mesh scaled to unit diagonal, anchors fixed,
    landmarks pulled by ``(weight / k) / 2 * sum_l |x_l - t_l|^2``. ``gamma`` scales the bending
    stiffness (thickness ``h = thickness * gamma^(1/3)``, bending ~ h^3, as in Fig. 9g/h).
    Projected Newton (per-element PSD Hessians + penalty Gauss-Newton term), each step capped at
    ``max_move`` x diag per vertex, backtracking on the total energy without flipping a
    triangle; converged when the Newton decrement is below 1e-10 of the energy."""
    import scipy.sparse as sp

    from plastic_deform.solver.backend import get_backend
    from plastic_deform.solver.plasticity import identity_plasticity
    from plastic_deform.solver.shell import Dofs, Shell

    t0 = time.perf_counter()
    V, F = case.vertices, case.triangles
    n, lm = len(V), case.landmarks
    center, scale = 0.5 * (V.min(0) + V.max(0)), _diag(V)
    X, T = (V - center) / scale, ((case.targets - center) / scale).ravel()
    backend = get_backend("auto")
    fixed = np.zeros((n, 3), bool)
    fixed[case.fixed] = True
    dofs = Dofs(n, fixed)
    shell = Shell(X, backend.topology(F, n), dofs, thickness * gamma ** (1 / 3), poisson)
    plastic = shell.forms(identity_plasticity(len(F)))
    C = dofs.x_to_free_rows(lm)
    w = weight / len(lm)

    def total(x):
        r = x[lm].ravel() - T
        return shell.energy(x, plastic) + 0.5 * w * (r @ r)

    x, converged, it = X.copy(), False, 0
    for it in range(1, max_iters + 1):
        d = shell.derivatives(x, plastic, hessian=True, project=True)
        g = d["gradient"] + w * (C.T @ (x[lm].ravel() - T))
        H = (d["K"] + w * (C.T @ C)).tocsc()
        H = H + sp.identity(H.shape[0], format="csc") * (1e-10 * abs(H.diagonal()).mean())
        dy = -backend.factor(H).solve(g)
        E0, slope = total(x), float(g @ dy)
        if -slope <= 1e-10 * abs(E0):
            converged = True
            break
        step = min(1.0, max_move / float(np.abs(dy).max()))
        for _ in range(30):
            x_new = dofs.add(x, dy, step)
            if _no_flip(x_new, x, F) and total(x_new) <= E0 + 1e-4 * step * slope:
                break
            step *= 0.5
        else:
            break
        x = x_new
    return PeerRun(x * scale + center, time.perf_counter() - t0, it, converged)


# -------------------------------------------------------------------------------------------
# Registry
# -------------------------------------------------------------------------------------------

METHODS = {"arap": arap, "laplacian": laplacian, "shapeop": shapeop, "elastic": elastic}

#: configs swept per method (the paper: "we tweaked constraint weights").
VARIANTS = {
    "arap": [{}],
    "laplacian": [{"repeat": 1}, {"repeat": 10}],
    "shapeop": [{"shape": s, "gamma": g} for s in ("similarity", "strain") for g in (1e2, 1e4, 1e6)],
    "elastic": [{"gamma": 1.0}, {"gamma": 1e3}],
}

_MODULES = {"arap": "igl", "laplacian": "bpy", "shapeop": "compas_shapeop._shapeop",
            "elastic": "plastic_deform.solver.shell"}


def available():
    """``{method: None if it can run here, else the reason}`` (import test only)."""
    import importlib.util

    out = {}
    for name, mod in _MODULES.items():
        try:
            found = importlib.util.find_spec(mod) is not None
        except ModuleNotFoundError:
            found = False
        out[name] = None if found else f"python module {mod!r} not installed"
    return out


def run_peer(method, case, config):
    """Run one peer ``method`` with ``config`` (a dict from ``VARIANTS``) -> :class:`PeerRun`."""
    return METHODS[method](case, **config)
