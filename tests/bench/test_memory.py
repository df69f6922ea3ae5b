"""bench/memory.py attributes resident memory to the phase that allocated it."""

import os
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))   # repository root -> `import bench`

from bench import memory  # noqa: E402

pytestmark = [
    pytest.mark.skipif(not Path("/proc/self/statm").exists(), reason="reads /proc (Linux)"),
    pytest.mark.skipif("MALLOC_MMAP_MAX_" in os.environ, reason="a kept heap stays resident after free"),
]


def test_a_phase_owns_the_memory_it_touches_and_not_its_caller_s():
    phases = memory.Phases(period=10.0)            # no thread sample: the exit sample decides
    with phases.phase("outer"):
        with phases.phase("alloc"):
            block = np.ones(200 * 2 ** 20 // 8)    # 200 MB, every page touched
        del block
        with phases.phase("idle"):
            pass
    stats = phases.stats
    assert stats["alloc"]["transient_mb"] > 150
    assert stats["idle"]["transient_mb"] < 50 and stats["alloc"]["calls"] == 1
    assert stats["outer"]["transient_mb"] < 50     # its own samples only: inner phases own theirs


def test_wrap_tags_calls_and_returns_their_result():
    class Solver:
        def step(self, x):
            return 2 * x

    phases = memory.Phases(period=10.0)
    phases.wrap(Solver, "step", "LM step")
    assert Solver().step(3) == 6 and Solver().step(4) == 8
    assert phases.stats["LM step"]["calls"] == 2 and not phases.stack
