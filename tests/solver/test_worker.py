"""solver.worker: a solve in a child process streams the same iterations and result as in this
process, hands errors back as the solver's own classes, and dies with its parent's pipe."""

import time

import numpy as np
import pytest

from plastic_deform.solver import LandmarkError, Settings, SolveResult, solve
from plastic_deform.solver.worker import Child

from solver_meshes import icosphere


def _problem(max_iters=4):
    X, F = icosphere(2)
    return dict(vertices=X, triangles=F, landmarks=np.array([0, 40]),
                targets=np.array([X[0] * 1.3, X[40]]), settings=Settings(max_iters=max_iters))


def test_child_streams_the_in_process_solve():
    request = _problem()
    here = []
    expected = solve(progress=lambda it, v: here.append((it.as_dict(), v)), **request)
    messages = list(Child(dict(request, preview=True)).messages())
    kinds = [m[0] for m in messages]
    assert kinds == ["iteration"] * len(here) + ["done"]
    for (_, it, v), (it_here, v_here) in zip(messages, here):
        assert it["index"] == it_here["index"]
        assert it["objective"] == pytest.approx(it_here["objective"], rel=1e-9)
        np.testing.assert_allclose(v, v_here, atol=1e-12)
    result = messages[-1][1]
    assert isinstance(result, SolveResult)  # this process's class, not a copy of it
    np.testing.assert_allclose(result.vertices, expected.vertices, atol=1e-12)
    np.testing.assert_allclose(result.plastic.as_array(), expected.plastic.as_array(), atol=1e-12)


def test_without_preview_no_vertices_are_sent():
    messages = list(Child(dict(_problem(max_iters=1), preview=False)).messages())
    assert all(m[2] is None for m in messages if m[0] == "iteration")


def test_bad_input_comes_back_as_the_solver_error_with_its_elements():
    request = _problem()
    request["targets"] = np.array([[np.nan, 0.0, 0.0], [0.0, 0.0, 1.0]])
    ((kind, err),) = list(Child(request).messages())
    assert kind == "error" and isinstance(err, LandmarkError)
    assert "landmarks" in err.elements and list(err.elements["landmarks"]) == [0]


def test_kill_ends_the_messages_at_once():
    child = Child(dict(_problem(max_iters=50), preview=False))
    messages = child.messages()
    assert next(messages)[0] == "iteration"
    t = time.perf_counter()
    child.kill()
    assert all(m[0] == "iteration" for m in messages)  # what was sent before, then the end
    assert time.perf_counter() - t < 1.0 and child.exit_code != 0


def test_child_exits_when_its_parent_closes_the_pipe():
    child = Child(dict(_problem(max_iters=50), preview=False))
    assert next(child.messages())[0] == "iteration"
    child.proc.stdin.close()  # what the parent's death does
    assert child.proc.wait(timeout=5) == 1
