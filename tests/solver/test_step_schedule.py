"""The pieces around the outer loop, alone: continuation stages, the trust region and the cache
rule of solver/reuse.py."""

import numpy as np

from plastic_deform.solver import Settings
from plastic_deform.solver.api import MODE_DEFAULTS
from plastic_deform.solver.continuation import Stage, first_stage, relaxed, resumed
from plastic_deform.solver.reuse import Reuse, fingerprint
from plastic_deform.solver.step_control import Step, TrustRegion


def test_continuation_thins_then_lowers_alpha_then_spreads_then_lowers_beta():
    s = Settings(alpha=1e-6, alpha_min=1e-7, beta=0.1, beta_min=0.01)
    stage = first_stage(s, thickness_start=0.04, thickness=0.01)
    assert stage.thinner and stage.halved().thickness == 0.02
    assert stage.halved().halved().halved().thickness == 0.01      # not below the final shell
    assert not stage.kept_at(0.04).thinner                          # a shell that buckles thinner
    schedule, covers = [], lambda spread: spread > 5
    while stage is not None:
        schedule.append((stage.alpha, stage.spread, stage.beta))
        stage = relaxed(stage, s, covers)
    assert schedule == [(1e-6, 1, 0.1), (1e-7, 1, 0.1), (1e-7, 3, 0.1), (1e-7, 9, 0.1), (1e-7, 9, 0.01)]
    assert relaxed(first_stage(s.replace(mode="grow"), 0.01, 0.01), s.replace(mode="grow", alpha_min=1e-6),
                   covers) is None                                  # grow mode keeps its bias


def test_an_edit_lowers_alpha_further_than_growth_unless_told():
    def floor(settings):
        stage = first_stage(settings, 0.01, 0.01)
        while (nxt := relaxed(stage, settings, lambda spread: True)) is not None and nxt.alpha < stage.alpha:
            stage = nxt
        return stage.alpha

    edit, grow = Settings(), Settings(mode="grow")
    assert floor(edit) == MODE_DEFAULTS["edit"]["alpha_min"] < floor(grow) == MODE_DEFAULTS["grow"]["alpha_min"]
    # An edit widens its cheap region at the grow floor, and once it covers the mesh drops α to
    # its floor in one stage (the bias keeps the problem well posed), not one stage per decade.
    stage, schedule = first_stage(edit, 0.01, 0.01), []
    for _ in range(6):
        schedule.append((stage.alpha, stage.spread, stage.beta))
        stage = relaxed(stage, edit, lambda spread: spread > 5)
    assert schedule == [(1e-6, 1, 0.1), (1e-7, 1, 0.1), (1e-8, 1, 0.1), (1e-8, 3, 0.1), (1e-8, 9, 0.1),
                        (1e-10, 9, 0.1)]
    assert (stage.alpha, stage.beta) == (1e-10, 0.01)
    # Growth lowered below the spreading α by an explicit floor still goes a decade at a time.
    grow_low = grow.replace(alpha_min=1e-10)
    at_spreading = Stage(alpha=1e-8, beta=0.0, spread=1.0, thickness=0.01, final_thickness=0.01)
    assert relaxed(at_spreading, grow_low, lambda spread: True).alpha == 1e-9
    assert floor(edit.replace(alpha_min=1e-7)) == floor(grow.replace(alpha_min=1e-7)) == 1e-7
    assert resumed(first_stage(edit, 0.01, 0.01), edit, alpha=1e-12).alpha == floor(edit)


def test_resume_never_goes_past_the_floors_nor_back():
    s = Settings(alpha=1e-6, alpha_min=1e-7, beta=0.1, beta_min=0.01)
    start = first_stage(s, 0.04, 0.01)
    stage = resumed(start, s, alpha=1e-9, thickness=0.001, beta=1.0, spread=0.5)
    assert (stage.alpha, stage.thickness, stage.beta, stage.spread) == (1e-7, 0.01, 0.1, 1.0)
    assert resumed(start, s, thickness=1.0).thickness == 0.04


def test_trust_region_shortens_and_adapts():
    step = Step(np.ones(2), np.zeros(0), np.array([0.0, 2.0]), (np.ones(2),), (-np.ones(2),))
    trust = TrustRegion(mu=1.0, reach=0.5, max_reach=0.5)
    short, moved = trust.clip(step)
    assert moved == 0.5 and np.allclose(short.dy, [0, 0.5]) and short.predicted_decrease() > 0
    assert trust.rejected(0.5) == TrustRegion(4.0, 0.25, 0.5)
    assert trust.rejected(0.5).accepted(0.9) == TrustRegion(4.0 / 3, 0.5, 0.5)
    assert trust.accepted(0.1).mu == 2.0 and trust.accepted(0.5) == trust
    assert not TrustRegion.accepts(1e-5) and TrustRegion(1e13, 1, 1).exhausted


def test_cache_hands_a_piece_back_only_for_its_inputs():
    reuse, built = Reuse(), []

    def build(tag):
        return lambda: built.append(tag) or tag

    key = fingerprint(np.arange(3.0), "python", 0.5)
    assert reuse.get("metric", key, build("a")) == "a"
    assert reuse.get("metric", fingerprint(np.arange(3.0), "python", 0.5), build("b")) == "a"
    assert reuse.get("metric", fingerprint(np.arange(3), "python", 0.5), build("c")) == "c"  # dtype
    assert reuse.get("metric", key, build("d")) == "d"      # one kept: "a" was dropped for "c"
    reuse.KEEP = {"pair": 2}
    for piece in (1, 2, 1, 3):                              # two kept: the oldest goes first
        reuse.get("pair", piece, build(piece))
    assert built == ["a", "c", "d", 1, 2, 3] and reuse.find("pair", 1) is None
    assert reuse.find("final", "x") is None
    reuse.after(lambda: built.append("next"))      # work for the next solve, done by finish() ...
    reuse.finish()
    reuse.after(lambda: built.append("dropped"))   # ... or dropped when a new solve starts first
    reuse.drop_pending()
    reuse.finish()
    assert built[-1] == "next"
    reuse.keep("final", "x", "state")
    assert reuse.find("final", "x") == "state" and reuse.hits["final"] == 1
