"""solver.worker: a solve in a child process streams the same iterations and result as in this
process, hands errors back as the solver's own classes, cancels on request, keeps what the next
solve on the same mesh can reuse, and dies with its parent's pipe."""

import dataclasses
import time

import numpy as np
import pytest

from plastic_deform.solver import LandmarkError, Settings, SolveResult, solve, warm_start
from plastic_deform.solver.reuse import Reuse
from plastic_deform.solver.worker import Child

from solver_meshes import icosphere


def _problem(max_iters=4, lift=1.3, mode="edit"):
    X, F = icosphere(2)
    return dict(vertices=X, triangles=F, landmarks=np.array([0, 40]),
                targets=np.array([X[0] * lift, X[40]]),
                settings=Settings(max_iters=max_iters, mode=mode))


@pytest.fixture
def child():
    c = Child()
    yield c
    c.kill()
    c.close()


def test_child_streams_the_in_process_solve(child):
    request = _problem()
    here = []
    expected = solve(progress=lambda it, v: here.append((it.as_dict(), v)), **request)
    messages = list(child.solve(dict(request, preview=True)))
    assert [m[0] for m in messages] == ["iteration"] * len(here) + ["done"]
    for (_, it, v), (it_here, v_here) in zip(messages, here):
        assert it["index"] == it_here["index"]
        assert it["objective"] == pytest.approx(it_here["objective"], rel=1e-9)
        np.testing.assert_allclose(v, v_here, atol=1e-12)
    result = messages[-1][1]
    assert isinstance(result, SolveResult)  # this process's class, not a copy of it
    np.testing.assert_allclose(result.vertices, expected.vertices, atol=1e-12)
    np.testing.assert_allclose(result.plastic.as_array(), expected.plastic.as_array(), atol=1e-12)


def test_next_solve_reuses_the_set_up_and_gives_the_same_answer(child):
    first = list(child.solve(_problem(max_iters=1)))[-1][1]
    request = _problem(lift=1.35)
    second = list(child.solve(request))[-1][1]
    assert "reused_shell_count" not in first.timings
    assert second.timings["reused_topology_count"] == second.timings["reused_shell_count"] == 1
    np.testing.assert_allclose(second.vertices, solve(**request).vertices, atol=1e-12)


def test_reuse_in_this_process_is_exact():
    reuse, request = Reuse(), _problem()
    solve(reuse=reuse, **_problem(lift=1.2))
    again = solve(reuse=reuse, **request)
    assert reuse.hits["shell"] == 1 and reuse.hits["metric"] == 1
    np.testing.assert_array_equal(again.vertices, solve(**request).vertices)
    moved = dict(request, vertices=request["vertices"] * 1.01)  # another rest shape: rebuilt
    solve(reuse=reuse, **moved)
    assert reuse.builds["shell"] == 2 and reuse.hits["topology"] == 2


@pytest.mark.parametrize("anchored", [True, False])
def test_warm_start_from_a_kept_result_skips_the_first_equilibrium(anchored):
    """A drag re-solve starts from the previous solve's equilibrium and factor (also when the
    part floats and its placement is a rigid motion) and ends where a solve without them does.
    In grow mode, whose answer does not depend on the path (an edit's continuation does)."""
    reuse, request = Reuse(), _problem(max_iters=30, lift=1.2, mode="grow")
    if anchored:
        request["fixed"] = np.array([20])
    first = solve(reuse=reuse, **request)
    (kept,) = reuse.kept(warm_start.KEPT)
    assert callable(kept._B)         # B of the final state: not computed for the result ...
    reuse.finish()                   # ... but by the child once the result is sent
    assert not callable(kept._B)
    drag = dict(request, targets=request["targets"] + [[0.02, 0.0, 0.0], [0.0, 0.0, 0.0]],
                warm_start=first.plastic)
    warm = solve(reuse=reuse, **drag)
    assert warm.converged and warm.timings["kept_equilibrium_count"] == 1
    assert warm.timings.get("newton_count", 0) < solve(**drag).timings["newton_count"]
    diag = np.linalg.norm(np.ptp(request["vertices"], axis=0))  # both within the solver's stops
    np.testing.assert_allclose(warm.vertices, solve(**drag).vertices, atol=1e-5 * diag)
    other = dict(drag, warm_start=dataclasses.replace(first.plastic, vertices=first.vertices * 1.01))
    assert "kept_equilibrium_count" not in solve(reuse=reuse, **other).timings  # not its shape


def test_small_drags_factor_no_stiffness_matrix_and_end_at_an_equilibrium():
    """Live drags of 1% (the live bench's): each warm re-solve confirms its trial equilibrium by
    a chord step with the kept factor, so it assembles and factors no K (nor the regularizer,
    which the child readies once a result is sent), and its shape is the equilibrium of its
    plastic state: a solve from that state alone moves no vertex."""
    X, F = icosphere(3)
    top, bottom = int(np.argmax(X[:, 2])), int(np.argmin(X[:, 2]))
    diag = np.linalg.norm(np.ptp(X, axis=0))
    request = dict(vertices=X, triangles=F, landmarks=np.array([top]), fixed=np.array([bottom]))
    reuse, target = Reuse(), X[top] * 1.3
    state = solve(reuse=reuse, targets=target[None], **request).plastic
    for _ in range(2):
        reuse.finish()
        target = target + [0.01 * diag, 0.0, 0.0]
        drag = solve(reuse=reuse, targets=target[None], warm_start=state, **request)
        assert drag.converged and drag.landmark_error_diag100 <= 0.1
        assert drag.timings.get("chord_count", 0) >= 1 and "factorization_count" not in drag.timings
        assert "factor_regularizer_count" not in drag.timings     # readied by finish()
        alone = solve(targets=target[None], warm_start=drag.plastic, settings=Settings(max_iters=0),
                      **request)
        np.testing.assert_allclose(alone.vertices, drag.vertices, atol=1e-7 * diag)
        state = drag.plastic


def test_without_preview_no_vertices_are_sent(child):
    messages = list(child.solve(dict(_problem(max_iters=1), preview=False)))
    assert all(m[2] is None for m in messages if m[0] == "iteration")


def test_bad_input_comes_back_as_the_solver_error_with_its_elements(child):
    request = _problem()
    request["targets"] = np.array([[np.nan, 0.0, 0.0], [0.0, 0.0, 1.0]])
    ((kind, err),) = list(child.solve(request))
    assert kind == "error" and isinstance(err, LandmarkError)
    assert list(err.elements["landmarks"]) == [0]
    assert list(child.solve(_problem(max_iters=1)))[-1][0] == "done"  # still serving


def test_cancel_ends_the_solve_with_a_cancelled_result(child):
    messages = child.solve(dict(_problem(max_iters=50, lift=2.0), preview=False))
    assert next(messages)[0] == "iteration"
    child.cancel()
    kind, result = list(messages)[-1][:2]
    assert kind == "done" and result.cancelled and child.alive


def test_kill_ends_the_messages_at_once(child):
    messages = child.solve(dict(_problem(max_iters=50, lift=2.0), preview=False))
    assert next(messages)[0] == "iteration"
    t = time.perf_counter()
    child.kill()
    assert all(m[0] == "iteration" for m in messages)  # what was sent before, then the end
    assert time.perf_counter() - t < 1.0 and not child.alive and child.exit_code != 0


def test_child_exits_when_its_parent_closes_the_pipe(child):
    assert list(child.solve(_problem(max_iters=1)))[-1][0] == "done"
    child.proc.stdin.close()  # what the parent's death does
    assert child.proc.wait(timeout=5) == 0
