"""bench/peers.py on squarespike (441 vertices): rest in -> rest out, hard constraints are met,
and bench/run.py's peer selection and comparison."""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from bench import peers  # noqa: E402
from bench.cases import get_case  # noqa: E402
from bench.run import compare, pick_best  # noqa: E402

pytest.importorskip("igl")


@pytest.fixture(scope="module")
def spike():
    return get_case("squarespike")


def _unmoved(case):
    """The same case with every handle's target at its rest position."""
    return dataclasses.replace(case, targets=case.vertices[case.landmarks].copy())


def test_arap_keeps_the_rest_mesh_without_motion(spike):
    r = peers.arap(_unmoved(spike))
    assert r.converged and np.abs(r.vertices - spike.vertices).max() < 1e-9


def test_arap_handles_and_anchors_are_hard(spike):
    r = peers.arap(spike)
    assert r.converged and r.iterations > 1
    assert np.abs(r.vertices[spike.landmarks] - spike.targets).max() < 1e-12
    assert np.abs(r.vertices[spike.fixed] - spike.vertices[spike.fixed]).max() < 1e-12
    free = np.setdiff1d(np.arange(spike.n_vertices), np.r_[spike.fixed, spike.landmarks])
    assert r.vertices[free, 2].max() > 0.05          # the plate follows the pulled vertex


def test_bending_stencils_share_their_edge():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]], float)
    F = np.array([[0, 1, 2], [2, 1, 3]])
    q = peers.interior_edge_quads(F)
    assert q.tolist() == [[0, 1, 2, 3]]                  # [c, a, b, d]: edge (1, 2)
    assert peers._curved(V, q).tolist() == [True]
    assert peers._curved(V * [1, 1, 0], q).tolist() == [False]


def test_shapeop_keeps_the_rest_mesh_without_motion(spike):
    if peers.available()["shapeop"]:
        pytest.skip(peers.available()["shapeop"])
    r = peers.shapeop(_unmoved(spike), shape="strain", max_iters=100)
    assert np.abs(r.vertices - spike.vertices).max() < 1e-9


def _variant(lm, p99):
    return {"status": "ok", "landmark_error_diag100": {"max": lm},
            "metrics": {"curvature_change": {"p99": p99}}}


def test_pick_best_prefers_smooth_among_those_reaching_the_landmarks():
    assert pick_best([_variant(5.0, 0.1), _variant(0.5, 9.0), _variant(0.1, 3.0)]) == 2
    assert pick_best([_variant(5.0, 0.1), _variant(2.0, 9.0)]) == 1
    assert pick_best([{"status": "error"}]) is None


def test_compare_skips_peers_that_stop_short():
    ours = {**_variant(0.01, 2.0), "case": "sphere", "total_seconds": 10.0, "run_id": "r"}
    ours["peers"] = {"arap": {**_variant(0.0, 4.0), "total_seconds": 0.1, "run_id": "r"},
                     "laplacian": {**_variant(6.0, 1.0), "total_seconds": 0.2, "run_id": "x"}}
    c = compare(ours)
    t = c["targets"]["dH_p99_below_every_peer"]
    assert t["applies"] and t["met"] is True and t["met_against_all_peers"] is False
    assert c["time_ratio_ours_to_peer"] == pytest.approx({"arap": 100.0, "laplacian": 50.0})
    assert c["same_run"] == {"arap": True, "laplacian": False} and c["missed"] == []


def test_compare_with_a_ground_truth_judges_by_the_distance_to_it():
    ours = {**_variant(0.0, 20.0), "case": "bunny_grow", "total_seconds": 1.0,
            "rms_to_ground_truth_percent_diag": 0.9}
    ours["metrics"]["ground_truth_curvature_change"] = {"p99": 27.0}
    ours["peers"] = {"arap": {**_variant(0.0, 10.0), "total_seconds": 0.1,
                              "rms_to_ground_truth_percent_diag": 14.0}}
    c = compare(ours)
    assert c["targets"]["rms_to_ground_truth_below_every_peer"]["met"] is True
    assert c["targets"]["dH_p99_below_every_peer"]["met"] is False
    assert "27" in c["targets"]["dH_p99_below_every_peer"]["note"]
    assert c["missed"] == ["dH_p99_below_every_peer"]


def test_compare_records_the_speed_and_memory_targets():
    ours = {**_variant(0.0, 1.0), "case": "armadillo25k", "n_triangles": 25000,
            "peak_memory_mb": 2500.0, "ratio_seconds_per_iteration_to_paper": 0.15}
    c = compare(ours)
    assert c["targets"]["seconds_per_iteration_fifth_of_paper"]["met"] is True
    memory = c["targets"]["peak_memory_2GB_at_25k_triangles"]
    assert memory["applies"] and memory["met"] is False
    assert c["missed"] == ["peak_memory_2GB_at_25k_triangles"]
    small = compare({**ours, "n_triangles": 5000, "ratio_seconds_per_iteration_to_paper": 0.5})
    assert small["missed"] == ["seconds_per_iteration_fifth_of_paper"]   # memory: not this size
