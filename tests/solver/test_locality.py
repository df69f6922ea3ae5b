"""Local edits: the two modes, the falloff radius, protect weights and loose parts that follow."""

import numpy as np
import pytest

from plastic_deform.solver import Settings, SolverError, solve
from plastic_deform.solver.linalg import rodrigues
from plastic_deform.solver.locality import HELD_HIGH, HELD_LOW, W_NEAR, locality, smoothstep
from plastic_deform.solver.plasticity import identity_plasticity

from solver_meshes import flat_grid, grid, icosphere


def areas(V, F):
    return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)


def plastic_change(result, part=slice(None)):
    """|p − p0| per face (``slice(0, 3)``: the stretch alone)."""
    p = result.plastic.as_array()
    return np.linalg.norm((p - identity_plasticity(len(p)))[:, part], axis=1)


def sphere_pull():
    """A unit icosphere with its +x pole pulled out by 0.4 and the −x pole held."""
    V, F = icosphere(3)
    tip, back = int(np.argmax(V[:, 0])), int(np.argmin(V[:, 0]))
    return V, F, [tip], [V[tip] + [0.4, 0.0, 0.0]], [back]


def far_faces(V, F, tip, fraction):
    diag = np.linalg.norm(np.ptp(V, axis=0))
    return np.linalg.norm(V[F].mean(axis=1) - V[tip], axis=1) > fraction * diag


def test_edit_keeps_the_far_shape_where_grow_scales_it():
    V, F, lm, tg, fixed = sphere_pull()
    far = far_faces(V, F, lm[0], 1 / 3)
    edit = solve(V, F, lm, tg, fixed)
    grow = solve(V, F, lm, tg, fixed, Settings(mode="grow"))
    for r in (edit, grow):
        assert r.landmark_error_diag100 <= 0.1, r.stop_reason
    edit_far = np.median(areas(edit.vertices, F)[far] / areas(V, F)[far])
    grow_far = np.median(areas(grow.vertices, F)[far] / areas(V, F)[far])
    assert abs(edit_far - 1) < 0.03, edit_far          # the rest keeps its size
    assert grow_far > 1.1, grow_far                     # grow spreads the growth over the sphere
    stretch = slice(0, 3)
    assert np.median(plastic_change(edit, stretch)[far]) < 0.25 * np.median(plastic_change(grow, stretch)[far])


def test_edit_relaxes_the_bias_only_while_landmarks_are_not_reached():
    V, F, lm, _, fixed = sphere_pull()
    near = solve(V, F, lm, [V[lm[0]] + [0.02, 0, 0]], fixed)
    assert (near.plastic.beta, near.plastic.spread) == (Settings().resolved("beta"), 1.0)
    # Far too stiff a start: the cheap region widens, then the bias weakens until it is reached.
    stiff = solve(V, F, lm, [V[lm[0]] + [0.3, 0, 0]], fixed, Settings(beta=100.0, max_iters=60))
    assert stiff.landmark_error_diag100 <= 0.1, stiff.stop_reason
    assert stiff.plastic.spread > 1.0 and stiff.plastic.beta < 100.0


def test_falloff_freezes_the_plastic_state_outside_the_radius():
    V, F, lm, tg, fixed = sphere_pull()
    diag = np.linalg.norm(np.ptp(V, axis=0))
    radius = 0.4
    outside = far_faces(V, F, lm[0], radius)
    r = solve(V, F, lm, tg, fixed, Settings(falloff=radius))
    assert r.landmark_error_diag100 <= 0.1
    np.testing.assert_array_equal(r.plastic.as_array()[outside], identity_plasticity(outside.sum()))
    # 0 = everywhere: the same edit then changes faces beyond the radius too
    everywhere = solve(V, F, lm, tg, fixed, Settings(falloff=0.0))
    assert plastic_change(everywhere)[outside].max() > 1e-4
    # Inside, the bias ramps smoothly from the pull out to the radius
    where = locality(V / diag, F, V[lm] / diag, np.array(tg) / diag, "edit", radius, np.zeros(len(V)))
    assert where.frozen.sum() == outside.sum()
    d = np.linalg.norm(V[F].mean(axis=1) - V[lm[0]], axis=1) / diag
    inside = ~where.frozen
    np.testing.assert_allclose(where.relaxed()[inside] - W_NEAR,
                               smoothstep((d[inside] - radius / 3) / (2 * radius / 3)), atol=1e-12)


@pytest.mark.parametrize("columns", [0, 4, 7, 9, 10])
def test_near_pull_bias_rises_as_anchors_hold_more_of_the_surface(columns):
    # A strip of 10 unit squares whose first ``columns`` squares are anchored: that share of
    # its area is held. Below HELD_LOW the near weight is W_NEAR bit for bit; it rises smoothly
    # to 1 at HELD_HIGH.
    V, F = flat_grid(10, 1)
    tip = int(np.argmax(V[:, 0] + V[:, 1]))
    target = V[[tip]] + [1.0, 0.0, 0.0]
    anchored = V[:, 0] <= columns
    diag = np.linalg.norm(np.ptp(V, axis=0))
    where = locality(V / diag, F, V[[tip]] / diag, target / diag, "edit", 0.0, np.zeros(len(V)),
                     anchored)
    share = columns / 10
    expected = W_NEAR + (1 - W_NEAR) * smoothstep((share - HELD_LOW) / (HELD_HIGH - HELD_LOW))
    assert where.near == pytest.approx(expected, abs=1e-12)
    assert (where.near == W_NEAR) == (share <= HELD_LOW)
    assert where.relaxed().min() == pytest.approx(expected, abs=1e-12)   # at the pulled tip


def test_protected_region_keeps_its_plastic_state_and_partial_weights_resist():
    V, F, lm, tg, fixed = sphere_pull()
    protect = np.zeros(len(V))
    ring = np.abs(V[:, 0] - 0.3) < 0.25                   # a band between the pull and the anchor
    protect[ring] = 1.0
    held = protect[F].mean(axis=1) >= 1.0
    r = solve(V, F, lm, tg, fixed, Settings(mode="grow"), protect=protect)
    assert held.sum() > 20
    np.testing.assert_array_equal(r.plastic.as_array()[held], identity_plasticity(held.sum()))
    assert r.landmark_error_diag100 <= 0.1               # the rest takes the change
    free = solve(V, F, lm, tg, fixed, Settings(mode="grow"))
    half = solve(V, F, lm, tg, fixed, Settings(mode="grow"),
                 protect=[[int(v), 0.5] for v in np.flatnonzero(ring)])
    assert plastic_change(half)[held].mean() < 0.5 * plastic_change(free)[held].mean()


@pytest.mark.parametrize("protect, match", [
    ([[0, 1.5]], r"\[0, 1\]"), ([[0, -0.1]], r"\[0, 1\]"), ([[0, float("nan")]], r"\[0, 1\]"),
    ([[10 ** 6, 1.0]], "vertex indices"), ([[0.5, 1.0]], "vertex indices"), (np.zeros(7), "shape"),
])
def test_bad_protect_weights_are_refused_and_change_nothing(protect, match):
    V, F, lm, tg, fixed = sphere_pull()
    before = V.copy()
    with pytest.raises(SolverError, match=match):
        solve(V, F, lm, tg, fixed, protect=protect)
    np.testing.assert_array_equal(V, before)


@pytest.mark.parametrize("changes, match", [
    ({"mode": "sculpt"}, "unknown mode"), ({"falloff": -0.1}, "falloff"),
    ({"falloff": float("nan")}, "falloff"), ({"beta": -1.0}, "beta"),
])
def test_bad_settings_are_refused(changes, match):
    with pytest.raises(SolverError, match=match):
        Settings(**changes)
    with pytest.raises(SolverError, match=match):
        Settings().replace(**changes)


def two_plates():
    """A 7 x 7 plate and a loose square floating 0.3 above its middle."""
    X, F = flat_grid(7, 7)
    loose, G = flat_grid(2, 2)
    loose = loose * 0.5 + [3.0, 3.0, 0.3]
    return np.vstack([X, loose]), np.vstack([F, G + len(X)]), len(X)


def test_loose_part_follows_the_surface_it_sits_on_and_can_stay():
    V, F, n = two_plates()
    hinge = np.flatnonzero(np.abs(V[:n, 1]) < 1e-9)
    lm = np.flatnonzero(np.abs(V[:n, 1] - V[:n, 1].max()) < 1e-9)[[0, -1]]
    R = rodrigues(np.array([0.8, 0.0, 0.0]))
    r = solve(V, F, lm, V[lm] @ R.T, fixed=hinge)
    assert any("follows part 0" in m for m in r.messages), r.messages
    np.testing.assert_allclose(r.vertices[n:], V[n:] @ R.T, atol=1e-6)   # turned with the plate
    stay = solve(V, F, lm, V[lm] @ R.T, fixed=hinge, settings=Settings(follow_loose_parts=False))
    np.testing.assert_array_equal(stay.vertices[n:], V[n:])
    assert any("left in place" in m for m in stay.messages)


def test_loose_part_scales_with_the_surface_in_grow_mode():
    V, F, n = two_plates()
    corners = np.flatnonzero((V[:n, 0] % 7 == 0) & (V[:n, 1] % 7 == 0))
    center = V[:n].mean(axis=0)
    r = solve(V, F, corners, center + 1.3 * (V[corners] - center), settings=Settings(mode="grow"))
    assert r.landmark_error_diag100 <= 0.1
    side = lambda P: np.linalg.norm(P[n + 1] - P[n])              # noqa: E731  (loose square's edge)
    assert side(r.vertices) / side(V) == pytest.approx(1.3, rel=1e-3)
    edit = solve(V, F, corners, center + 1.3 * (V[corners] - center), settings=Settings(beta=0.0))
    assert side(edit.vertices) / side(V) == pytest.approx(1.0, abs=1e-9)   # edit: rigid only
