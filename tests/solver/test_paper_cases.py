"""The paper's own cases: Fig. 17c (uniform growth from one landmark), the Botsch–Sorkine
benchmark on its real meshes, the Fig. 8 arch, the Fig. 10 beetle, the Fig. 17l ears (Table 1
measure: landmark error on a bounding-box diagonal of 100), and Fig. 9's promise of a local edit
on Blender's Suzanne. Each case runs on its mode with the defaults (bench/cases.py).

These are the slowest solver tests (about a minute each on 2 cores); they run in `make test`.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))   # repository root -> `import bench`

from bench import cases as C  # noqa: E402
from bench import metrics as M  # noqa: E402
from plastic_deform.solver import Settings, solve  # noqa: E402

needs_meshes = pytest.mark.skipif(not (C.mesh_dir() / "SOURCES.md").is_file(),
                                  reason=f"shared meshes not found at {C.mesh_dir()}")


def run(case, **changes):
    settings = Settings().replace(**{**case.settings, **changes})
    return solve(case.vertices, case.triangles, case.landmarks, case.targets, case.fixed, settings)


@needs_meshes
def test_fig17c_one_landmark_grows_the_bunny_uniformly():
    case = C.get_case("bunny_grow")
    assert len(case.landmarks) == 1 and len(case.fixed) == 1 and case.settings["mode"] == "grow"
    # Uniform growth keeps curvatures in this model (docs/design.md §3), so the equilibrium is the scaled
    # shape only as h -> 0: growth edits want a thinner shell than the default 0.01 (which gives
    # 1.6%), and the case asks for 0.003. The solve starts at thickness_start = 0.01 and thins.
    assert case.settings["thickness"] == 0.003
    r = run(case)
    diag = np.linalg.norm(np.ptp(case.vertices, axis=0))
    rms = np.sqrt(((r.vertices - case.ground_truth) ** 2).sum(1).mean()) / diag
    print(f"bunny 1.5x: RMS to the exact scale {100 * rms:.3f}% of the diagonal, "
          f"{len(r.iterations) - 1} iterations, {r.total_seconds:.1f} s")
    assert r.converged
    assert rms < 0.01


def reaches_its_landmarks(name):
    """Solve case ``name`` with its settings; assert it converges within 0.5 (diag 100) of its
    landmarks without breaking a triangle. Returns (case, result, area ratio stats)."""
    case = C.get_case(name)
    r = run(case)
    area = M.area_ratio_stats(case.vertices, r.vertices, case.triangles)
    print(f"{name}: landmark error {r.landmark_error_diag100:.3f} (diag 100), "
          f"{len(r.iterations) - 1} iterations, {r.total_seconds:.1f} s, {r.stop_reason}, "
          f"mean area ratio {area['mean']:.3f}")
    assert r.converged, r.stop_reason
    assert r.landmark_error_diag100 <= 0.5
    quality = M.flipped_or_collapsed(case.vertices, r.vertices, case.triangles)
    assert quality["count"] == 0, quality
    return case, r, area


@needs_meshes
@pytest.mark.parametrize("name", ["cylinder", "bar", "cactus"])  # settings in bench/cases.py
def test_botsch_sorkine_cases_converge_onto_their_handles(name):
    case, r, area = reaches_its_landmarks(name)
    # Large rotations, small strains (paper Fig. 12): the surface keeps its size. With β = 0
    # the bent cylinder necked down to a mean area ratio of 0.38.
    assert area["mean"] >= 0.8, area
    np.testing.assert_array_equal(r.vertices[case.fixed], case.vertices[case.fixed])


def test_fig8_tube_grows_into_an_arch():
    # With β = 0 it wrinkled at the lifted ring and stopped at 3.46.
    case, r, area = reaches_its_landmarks("tube")
    assert area["mean"] >= 1.1                      # the arch is longer than the tube: it grew


@needs_meshes
def test_fig10_one_landmark_lengthens_the_beetle_without_ballooning():
    # The hood moves by a quarter of the car's length; with the default damping the whole car
    # grew (mean area ratio 1.84) and stalled at 9.4.
    case, r, area = reaches_its_landmarks("beetle")
    assert area["mean"] <= 1.5, area


@needs_meshes
def test_fig17l_both_ears_bend_and_stretch_without_widening():
    # Both tips to 1.5x their chord turned 30 degrees forward, the body held: the ears must grow,
    # lengthwise. With the near-pull bias of a mostly free mesh (1e-2) they also widened, to a
    # mean area ratio of 2.15 and 2.25.
    case, r, _ = reaches_its_landmarks("bunny_ears")
    for name, ear in case.regions.items():
        grown = M.region_area_ratio(case.vertices, r.vertices, case.triangles, ear)
        assert 1.3 <= grown["mean"] <= 1.8, (name, grown)
    assert M.self_intersections(r.vertices, case.triangles) == 0


def test_fig9_promise_an_ear_pull_on_suzanne_keeps_the_rest_of_the_head():
    """Edit mode, the defaults: one ear tip of Blender's Suzanne (data/meshes) pulled 0.8 up and
    out, one anchor on the back of the head. The ear is reached, faces farther than a third of
    the size from it keep their area, and the loose eyes stay in their sockets."""
    case, r, area = reaches_its_landmarks("suzanne")
    assert r.landmark_error_diag100 <= 0.1
    far = M.far_area_ratio(case.vertices, r.vertices, case.triangles, case.landmarks, case.targets)
    assert far["faces"] > 1000 and abs(far["median"] - 1) < 0.03, far
    assert area["max"] > 1.5                         # the ear did grow
    drift = M.loose_part_drift(case.vertices, r.vertices, case.triangles)
    assert len(drift) == 2 and max(drift) < 0.5, drift
    assert sum("follows part" in m for m in r.messages) == 2, r.messages
    # Today's behaviour in grow mode: the whole head grows and the eyes move with it.
    grow = run(case, mode="grow")
    far_grow = M.far_area_ratio(case.vertices, grow.vertices, case.triangles, case.landmarks,
                                case.targets)
    assert far_grow["median"] > 1.3, far_grow
