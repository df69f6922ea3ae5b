"""Mirror symmetry: the mirror map of a mesh and of its plastic DoFs, checked against the
energy (exact invariance) and against solves (symmetric results)."""

import numpy as np
import pytest

from plastic_deform.solver import Settings, solve
from plastic_deform.solver.errors import LandmarkError, MeshError
from plastic_deform.solver.linalg import rodrigues
from plastic_deform.solver.plasticity import identity_plasticity
from plastic_deform.solver.shell import Dofs, Shell
from plastic_deform.solver.symmetry import mirror_map, mirrored_landmarks

from solver_meshes import grid, icosphere, topology


def _random_state(m, rng):
    p = identity_plasticity(m)
    p[:, :3] += 0.2 * rng.standard_normal((m, 3))
    p[:, 3:] = 0.3 * rng.standard_normal((m, 3))
    return p


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_mirror_map_of_a_symmetric_mesh(axis):
    X, F = icosphere(2)
    mirror = mirror_map(X, F, axis)
    a = "xyz".index(axis)
    np.testing.assert_allclose(X[mirror.vertices],
                               mirror.reflect(X), atol=1e-12)
    assert (mirror.vertices[mirror.vertices] == np.arange(len(X))).all()        # an involution
    assert (np.sort(mirror.vertices[F[mirror.faces]], axis=1) == np.sort(F, axis=1)[mirror.faces[mirror.faces]]).all()
    on_plane = np.abs(X[:, a]) < 1e-12
    assert (mirror.vertices[on_plane] == np.flatnonzero(on_plane)).all()


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_energy_is_invariant_under_the_mirror(axis):
    """E(mirror(x); S p) = E(x; p) for a random configuration and plastic state: S maps the
    stretch (in each face's frame) and the rotations exactly."""
    rng = np.random.default_rng(1)
    X, F = icosphere(2)
    mirror = mirror_map(X, F, axis)
    shell = Shell(X, topology(F, len(X)), Dofs(len(X), np.zeros((len(X), 3), bool)), 0.05, 0.3)
    x = X + 0.05 * rng.standard_normal(X.shape)
    p = _random_state(len(F), rng)
    e = shell.energy(x, shell.forms(p))
    e_mirror = shell.energy(mirror.positions(x), shell.forms(mirror.plastic(p)))
    assert e > 1e-3
    assert abs(e_mirror - e) <= 1e-10 * e
    np.testing.assert_allclose(mirror.plastic(mirror.plastic(p)), p, atol=1e-12)   # S² = I


def test_a_wrong_map_breaks_the_invariance():
    """The energy test can fail: the rotations mapped like positions (R θ, not −R θ) do."""
    rng = np.random.default_rng(2)
    X, F = icosphere(2)
    mirror = mirror_map(X, F, "x")
    shell = Shell(X, topology(F, len(X)), Dofs(len(X), np.zeros((len(X), 3), bool)), 0.05, 0.3)
    x, p = X, _random_state(len(F), rng)
    p[:, :3] = identity_plasticity(len(F))[:, :3]      # only bending: the rotations' doing
    wrong = mirror.plastic(p)
    wrong[:, 3:] *= -1.0
    e = shell.energy(x, shell.forms(p))
    assert abs(shell.energy(mirror.positions(x), shell.forms(mirror.plastic(p))) - e) <= 1e-10 * e
    assert abs(shell.energy(mirror.positions(x), shell.forms(wrong)) - e) > 1e-3 * e


def test_asymmetric_mesh_is_refused():
    X, F = grid(n=5, bump=0.2, jitter=0.05, seed=3)
    with pytest.raises(MeshError, match="not mirror-symmetric about x") as info:
        mirror_map(X, F, "x")
    assert info.value.elements["vertices"].size > 0


def test_landmarks_get_their_mirror_partners():
    import scipy.sparse as sp

    X, F = icosphere(2)
    mirror = mirror_map(X, F, "x")
    n = len(X)
    v = int(np.argmax(X[:, 0]))
    t = int(np.argmax(X[F].mean(axis=1)[:, 0] + 0.5 * X[F].mean(axis=1)[:, 2]))   # a face off the plane
    W = sp.csr_matrix((np.r_[1.0, 0.2, 0.3, 0.5], (np.r_[0, 1, 1, 1], np.r_[v, F[t]])), shape=(2, n))
    targets = np.array([[1.5, 0.1, 0.2], [0.7, 0.2, 0.9]])
    W2, tg, w = mirrored_landmarks(mirror, W, targets, np.array([2.0, 1.0]), 2.0)
    assert W2.shape == (4, n) and w.tolist() == [2.0, 1.0, 2.0, 1.0]
    np.testing.assert_allclose(W2 @ X, np.vstack([W @ X, mirror.reflect(W @ X)]), atol=1e-12)
    np.testing.assert_allclose(tg[2:], mirror.reflect(targets))
    again, _, _ = mirrored_landmarks(mirror, W2, tg, w, 2.0)            # closed: nothing added
    assert again.shape == (4, n)
    bad = tg.copy()
    bad[2, 1] += 0.3
    with pytest.raises(LandmarkError, match="mirrored targets"):
        mirrored_landmarks(mirror, W2, bad, w, 2.0)


def _sphere_pull(axis="x"):
    X, F = icosphere(3)
    right = int(np.argmax(X[:, 0] + 0.3 * X[:, 2]))     # off the plane, off the axes
    top = int(np.argmax(X[:, 2]))
    bottom = int(np.argmin(X[:, 2]))
    target = X[right] * 1.3 + [0.0, 0.1, 0.0]
    return X, F, np.array([right, top]), np.array([target, X[top] + [0.05, 0.0, 0.2]]), np.array([bottom])


@pytest.mark.parametrize("mode", ["edit", "grow"])
def test_symmetric_solve_gives_a_mirror_symmetric_result(mode):
    """One landmark off the plane (its partner is added), one on the plane pulled off it: the
    result is mirror-symmetric and the plane landmark stays on the plane."""
    X, F, lm, tg, fixed = _sphere_pull()
    s = Settings(mode=mode, symmetry="x", max_iters=12)
    r = solve(X, F, lm, tg, fixed, s)
    mirror = mirror_map(X, F, "x")
    size = np.linalg.norm(np.ptp(X, axis=0))
    asym = np.abs(r.vertices - mirror.positions(r.vertices)).max() / size
    assert asym <= 1e-6, asym
    P = r.plastic.as_array()
    np.testing.assert_allclose(mirror.plastic(P), P, atol=1e-9)       # the plastic state is symmetric
    assert abs(r.vertices[lm[1], 0]) <= 1e-6 * size                   # stays on the plane
    partner = mirror.vertices[lm[0]]
    assert np.linalg.norm(r.vertices[partner] - mirror.reflect(tg[:1])[0]) < 0.02 * size
    assert any("symmetric about x: 1 landmarks mirrored" in m for m in r.messages)
    plain = solve(X, F, lm, tg, fixed, Settings(mode=mode, max_iters=12))
    assert np.abs(plain.vertices - mirror.positions(plain.vertices)).max() / size > 1e-3   # one-sided


def test_symmetry_on_an_asymmetric_mesh_is_a_clear_error():
    X, F = grid(n=5, bump=0.2, jitter=0.05, seed=3)
    with pytest.raises(MeshError, match="not mirror-symmetric"):
        solve(X, F, [0], [X[0] + 0.1], [len(X) - 1], Settings(symmetry="x"))


def test_unknown_symmetry_is_refused():
    from plastic_deform.solver.errors import SolverError
    with pytest.raises(SolverError, match="unknown symmetry 'w'"):
        Settings(symmetry="w")



def _quad_grid(nx=6, ny=4):
    """A flat grid of quads on [-1, 1] x [0, 1], symmetric about x = 0 (the plane runs along
    grid lines), as polygons."""
    xs, ys = np.linspace(-1, 1, nx + 1), np.linspace(0, 1, ny + 1)
    X = np.array([[x, y, 0.0] for y in ys for x in xs])
    idx = lambda i, j: j * (nx + 1) + i   # noqa: E731
    quads = [[idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)] for j in range(ny) for i in range(nx)]
    return X, quads


def test_mirror_fan_splits_mirror_quads_into_mirror_triangles():
    from plastic_deform.solver.mesh import triangulate
    from plastic_deform.solver.symmetry import mirror_fan, mirror_partners

    X, quads = _quad_grid()
    with pytest.raises(MeshError, match="no mirrored triangle"):      # the plain fan is one-sided
        mirror_map(X, triangulate(quads)[0], "x")
    tris, owner = mirror_fan(quads, mirror_partners(X, "x"))
    assert tris.shape == (2 * len(quads), 3) and (np.bincount(owner) == 2).all()
    mirror = mirror_map(X, tris, "x")
    assert (mirror.faces[mirror.faces] == np.arange(len(tris))).all()
    for t, f in enumerate(tris):                                       # each triangle in its quad
        assert set(f) <= set(quads[owner[t]])


def _half_and_whole(frames=None, axis="x", seed=4):
    """The half shell of a mirror-symmetric solve and the whole one on an icosphere, at a random
    symmetric (x, p), with two mirrored vertices held."""
    rng = np.random.default_rng(seed)
    X, F = icosphere(2)
    mirror = mirror_map(X, F, axis)
    n = len(X)
    held = np.zeros((n, 3), bool)
    held[[0, mirror.vertices[0]]] = True
    p = mirror.symmetric_plastic(_random_state(len(F), rng))
    x = mirror.symmetric_positions(X + 0.05 * rng.standard_normal(X.shape))
    topo = topology(F, n)
    whole = Shell(X, topo, Dofs(n, held, frames), 0.05, 0.3)
    dofs = Dofs(n, held, frames, mirror=(mirror.vertices, mirror.reflection()))
    half = Shell(X, topo, dofs, 0.05, 0.3, *mirror.elements(), mirror.plastic_projection())
    return mirror, whole, half, x, whole.forms(p)


@pytest.mark.parametrize("frames", ["none", "selection", "general"])
def test_the_half_shell_has_the_whole_derivatives_along_symmetric_displacements(frames):
    """One face of each mirror pair, weight 2: E, Pᵀ g, Pᵀ K P and Pᵀ B Π of the whole shell, and
    its own gradient is the finite difference of its energy along the symmetric displacements.
    Frames: gauge frames (a) that keep P a signed selection, folded into the assembly, (b) that
    do not (P applied after it)."""
    X, F = icosphere(2)
    mirror = mirror_map(X, F, "x")
    Q = rodrigues(np.array([0.3, -0.2, 0.5]))
    v = int(np.flatnonzero(mirror.vertices > np.arange(len(X)))[3])
    R = mirror.reflection()
    chosen = {"none": None, "selection": {v: Q, int(mirror.vertices[v]): R @ Q @ R},
              "general": {v: Q}}[frames]
    mirror, whole, half, x, plastic = _half_and_whole(chosen)
    assert (half.dofs.selection() is None) == (frames == "general")
    a, b = whole.derivatives(x, plastic, mixed=True), half.derivatives(x, plastic, mixed=True)
    P = half.dofs.P
    assert half.energy(x, plastic) == pytest.approx(whole.energy(x, plastic), rel=1e-12)
    assert b["energy"] == pytest.approx(a["energy"], rel=1e-12)
    np.testing.assert_allclose(b["gradient"], P.T @ a["gradient"], atol=1e-13)
    np.testing.assert_allclose(b["K"].toarray(), (P.T @ a["K"] @ P).toarray(), atol=1e-12)
    np.testing.assert_allclose(b["B"].toarray(), (P.T @ a["B"] @ mirror.plastic_projection()).toarray(),
                               atol=1e-12)
    q = _random_state(len(F), np.random.default_rng(6))
    np.testing.assert_allclose((mirror.plastic_projection() @ q.ravel()).reshape(q.shape),
                               mirror.symmetric_plastic(q), atol=1e-13)      # Π is (I + S)/2
    assert P.shape[1] < 0.55 * P.shape[0]                       # about half the unknowns
    dz = np.random.default_rng(5).standard_normal(P.shape[1])
    h = 1e-6
    e = [half.energy(half.dofs.add(x, dz, s), plastic) for s in (h, -h)]
    assert (e[0] - e[1]) / (2 * h) == pytest.approx(b["gradient"] @ dz, rel=1e-6)
    moved = half.dofs.add(x, dz, 0.01)
    np.testing.assert_allclose(moved, mirror.positions(moved), atol=1e-12)   # stays symmetric


def test_a_frame_that_breaks_the_mirror_is_refused():
    X, F = icosphere(2)
    mirror = mirror_map(X, F, "x")
    plane = int(np.flatnonzero(mirror.vertices == np.arange(len(X)))[0])
    with pytest.raises(ValueError, match="does not fit the mirror"):
        Dofs(len(X), np.zeros((len(X), 3), bool), {plane: rodrigues(np.array([0.2, 0.4, 0.1]))},
             mirror=(mirror.vertices, mirror.reflection()))
    with pytest.raises(ValueError, match="do not combine"):
        Dofs(len(X), np.zeros((len(X), 3), bool), tie=object(), mirror=(mirror.vertices, mirror.reflection()))
    held = np.zeros((len(X), 3), bool)
    held[int(np.flatnonzero(mirror.vertices > np.arange(len(X)))[0])] = True   # its partner is not
    with pytest.raises(ValueError, match="not mirror-closed"):
        Dofs(len(X), held, mirror=(mirror.vertices, mirror.reflection()))


@pytest.mark.parametrize("anchors", ["one", "line in the plane", "three"])
def test_the_half_solve_is_the_whole_symmetric_solve(anchors, monkeypatch):
    """The solve on one mirror half (the symmetric displacements, half the elements) ends where
    the symmetric solve on the whole mesh does, for each gauge it handles: one anchor (the
    rotation about the plane's normal stays a rigid DoF), anchors on a line in the plane (the
    mirror pins the spin about it), anchors that pin every motion."""
    from plastic_deform.solver import api

    X, F, lm, tg, fixed = _sphere_pull()
    back = int(np.argmax(X[:, 1]))
    fixed = {"one": fixed, "line in the plane": np.r_[fixed, back],
             "three": np.r_[fixed, back, int(np.argmax(X[:, 0] - X[:, 2]))]}[anchors]
    s = Settings(symmetry="x", max_iters=6)
    half = solve(X, F, lm, tg, fixed, s)
    assert "solved on one mirror half" in half.messages
    assert any("one anchor" in m for m in half.messages) == (anchors == "one")
    monkeypatch.setattr(api, "mirror_gauge", lambda *a: None)
    whole = solve(X, F, lm, tg, fixed, s)
    assert "solved on the whole mesh (a part without anchors that hold it)" in whole.messages
    assert len(half.iterations) == len(whole.iterations)
    size = np.linalg.norm(np.ptp(X, axis=0))
    assert np.abs(half.vertices - whole.vertices).max() <= 1e-5 * size
    assert half.landmark_error_diag100 == pytest.approx(whole.landmark_error_diag100, abs=1e-4)
