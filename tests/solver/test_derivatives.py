"""Every derivative of docs/design.md §5 against central finite differences, on random meshes with
boundary and random non-zero plasticity."""

import numpy as np
import pytest

from plastic_deform.solver.forms import SecondForm, first_form, first_form_hessian, stencil_slots
from plastic_deform.solver.linalg import left_jacobian, rodrigues
from plastic_deform.solver.plasticity import PlasticForms, RestGeometry, identity_plasticity
from plastic_deform.solver.shell import BLOCK_FACES, Dofs, Shell, face_blocks

from solver_meshes import grid, topology

H = 1e-6


@pytest.fixture(scope="module")
def mesh():
    X, F = grid(4, bump=0.3, jitter=0.3, seed=1)
    return X, F, topology(F, len(X))


@pytest.fixture(scope="module")
def plastic_p(mesh):
    m = len(mesh[1])
    return identity_plasticity(m) + 0.2 * np.random.default_rng(2).standard_normal((m, 6))


def central(f, x, h=H):
    """Central differences of f (array-valued) w.r.t. each entry of x: (x.size, *f.shape)."""
    out = []
    for i in range(x.size):
        xp, xm = x.copy().ravel(), x.copy().ravel()
        xp[i] += h
        xm[i] -= h
        out.append((f(xp.reshape(x.shape)) - f(xm.reshape(x.shape))) / (2 * h))
    return np.array(out)


def test_rotation_left_jacobian():
    rng = np.random.default_rng(0)
    for theta in [rng.standard_normal(3), 1e-6 * rng.standard_normal(3), np.zeros(3)]:
        v = rng.standard_normal(3)
        fd = central(lambda t: rodrigues(t) @ v, theta)          # (3 dirs, 3)
        Rv = rodrigues(theta) @ v
        S = np.array([[0, -Rv[2], Rv[1]], [Rv[2], 0, -Rv[0]], [-Rv[1], Rv[0], 0]])
        np.testing.assert_allclose(fd.T, -S @ left_jacobian(theta), atol=1e-8)


def test_first_form_jacobian_and_hessian(mesh):
    X, F, _ = mesh
    rng = np.random.default_rng(3)
    x = X + 0.05 * rng.standard_normal(X.shape)
    g = rng.standard_normal((len(F), 3))
    _, J = first_form(x, F)
    Hs = first_form_hessian(g)
    for t in [0, 7]:
        loc = x[F[t]]
        fd = central(lambda y: first_form(y, np.array([[0, 1, 2]]))[0][0], loc)   # (9, 3)
        np.testing.assert_allclose(fd.T, J[t], atol=1e-7)
        fdH = central(lambda y: g[t] @ first_form(y, np.array([[0, 1, 2]]))[1][0], loc)
        np.testing.assert_allclose(fdH, Hs[t], atol=1e-7)


def test_second_form_matches_eq12_and_derivatives(mesh):
    X, F, topo = mesh
    x = X + 0.05 * np.random.default_rng(4).standard_normal(X.shape)
    sf = SecondForm(x, F, topo.opposite)
    # Literal Eq. 12 from mid-edge normals.
    N = np.cross(x[F[:, 1]] - x[F[:, 0]], x[F[:, 2]] - x[F[:, 0]])
    for t in range(len(F)):
        n = []
        for e in range(3):
            u = topo.neighbors[t, e]
            mvec = N[t] + (N[u] if u >= 0 else 0)
            n.append(mvec / np.linalg.norm(mvec))
        xi, xj, xk = x[F[t]]
        b = 2 * np.array([[(n[0] - n[1]) @ (xi - xj), (n[0] - n[1]) @ (xi - xk)],
                          [(n[0] - n[2]) @ (xi - xj), (n[0] - n[2]) @ (xi - xk)]])
        np.testing.assert_allclose(sf.b[t], b, atol=1e-12)
    for t in [0, 5, 9]:
        for e in range(3):
            verts = list(F[t]) + [topo.opposite[t, e]]

            def local(y, what):
                xx = x.copy()
                for k, v in enumerate(verts):
                    if v >= 0:
                        xx[v] = y[k]
                return getattr(SecondForm(xx, F, topo.opposite), what)[t, e]
            loc = np.array([x[v] if v >= 0 else np.zeros(3) for v in verts])
            np.testing.assert_allclose(central(lambda y: local(y, "II"), loc), sf.grad[t, e], atol=1e-7)
            fdH = central(lambda y: local(y, "grad"), loc)
            mask = np.repeat([v >= 0 for v in verts], 3)
            only_e = np.zeros((len(F), 3))
            only_e[t, e] = 1.0
            H = sf.hessian(only_e)[t][np.ix_(stencil_slots(e), stencil_slots(e))]
            np.testing.assert_allclose(fdH[np.ix_(mask, mask)], H[np.ix_(mask, mask)], atol=1e-6)
    w = np.random.default_rng(5).standard_normal((len(F), 3))  # weighted sum = sum of the parts
    parts = sum(sf.hessian(w * np.eye(3)[e]) for e in range(3))
    np.testing.assert_allclose(sf.hessian(w), parts, atol=1e-12)


def test_plastic_forms_derivatives(mesh, plastic_p):
    X, F, topo = mesh
    rest = RestGeometry(X, F, topo.neighbors)
    p = plastic_p
    pf = PlasticForms(rest, p)
    assert pf._derivatives is None          # computed on first use (only B needs them)
    for t in [0, 4, 11]:
        cols = [(t, c) for c in range(6)] + [(topo.neighbors[t, e], 3 + c) for e in range(3) for c in range(3)]
        for j, (u, c) in enumerate(cols):
            if u < 0:
                assert not pf.dbbar[t, j].any()
                continue
            def forms(v):
                q = p.copy()
                q[u, c] = v[0]
                f = PlasticForms(rest, q)
                return np.concatenate([f.abar[t].ravel(), f.bbar[t].ravel()])
            fd = central(forms, np.array([p[u, c]]))[0]
            np.testing.assert_allclose(fd[:4], pf.dabar[t, j].ravel(), atol=1e-7)
            np.testing.assert_allclose(fd[4:], pf.dbbar[t, j].ravel(), atol=1e-7)


@pytest.mark.parametrize("gauge", [False, True])
def test_energy_gradient_hessian_and_mixed(mesh, plastic_p, gauge):
    X, F, topo = mesh
    n, m = len(X), len(F)
    fixed = np.zeros((n, 3), bool)
    frames = {}
    if gauge:   # a rotated gauge frame with two pinned coordinates exercises the y-frame blocks
        frames = {5: rodrigues(np.array([0.3, -0.2, 0.5]))}
        fixed[5, 1:] = True
    fixed[0] = True
    dofs = Dofs(n, fixed, frames)
    shell = Shell(X, topo, dofs, thickness=0.05, poisson=0.3)
    x = X + 0.03 * np.random.default_rng(5).standard_normal(X.shape)
    plastic = shell.forms(plastic_p)
    d = shell.derivatives(x, plastic, hessian=True, mixed=True)
    K, B = d["K"].toarray(), d["B"].toarray()
    np.testing.assert_allclose(K, K.T, atol=1e-14)
    E = lambda dy: shell.energy(dofs.add(x, dy), plastic)  # noqa: E731
    gradient = lambda dy: shell.derivatives(dofs.add(x, dy), plastic, hessian=False)["gradient"]  # noqa: E731
    zero = np.zeros(dofs.n_free)
    np.testing.assert_allclose(central(E, zero), d["gradient"], atol=1e-9, rtol=1e-6)
    np.testing.assert_allclose(central(gradient, zero), K, atol=1e-8, rtol=1e-5)
    force = lambda q: shell.derivatives(x, shell.forms(q.reshape(m, 6)), hessian=False)["gradient"]  # noqa: E731
    np.testing.assert_allclose(central(force, plastic_p.ravel()).T, B, atol=1e-8, rtol=1e-5)


def test_blocks_of_faces_in_parallel_sum_to_the_one_block_result(mesh, plastic_p):
    """The element loops run on blocks of faces in threads; any split gives the same energy,
    gradient, K and B (with a rotated gauge frame, whose blocks are rotated block by block)."""
    X, F, topo = mesh
    n, m = len(X), len(F)
    fixed = np.zeros((n, 3), bool)
    fixed[0], fixed[5, 1:] = True, True
    dofs = Dofs(n, fixed, {5: rodrigues(np.array([0.3, -0.2, 0.5]))})
    x = X + 0.03 * np.random.default_rng(6).standard_normal(X.shape)
    results = []
    for split in ([0, m], [0, 5, 11, m], list(range(m + 1))):
        blocks = [slice(a, b) for a, b in zip(split[:-1], split[1:])]
        shell = Shell(X, topo, dofs, thickness=0.05, poisson=0.3, blocks=blocks)
        plastic = shell.forms(plastic_p)
        d = shell.derivatives(x, plastic, hessian=True, mixed=True)
        results.append((shell.energy(x, plastic), d["energy"], d["gradient"], d["K"].toarray(),
                        d["B"].toarray()))
    for other in results[1:]:
        for a, b in zip(results[0], other):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    assert results[0][0] == pytest.approx(results[0][1], rel=1e-12)  # energy alone = with derivatives


def test_face_blocks_cover_the_faces_once_and_split_only_big_meshes():
    assert face_blocks(100, workers=2) == [slice(0, 100)]
    for m, workers in [(5000, 2), (50_000, 2), (9999, 3)]:
        blocks = face_blocks(m, workers)
        assert np.array_equal(np.concatenate([np.arange(m)[b] for b in blocks]), np.arange(m))
        assert len(blocks) >= workers
        assert max(b.stop - b.start for b in blocks) <= max(BLOCK_FACES, -(-m // workers))
