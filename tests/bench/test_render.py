"""bench/render.py renders a labelled strip, one panel per method (headless bpy + Cycles CPU)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))   # repository root -> `import bench`

from bench import cases as C  # noqa: E402
from bench import render as R  # noqa: E402

pytest.importorskip("PIL")


def test_render_strip(tmp_path):
    pytest.importorskip("bpy")
    from PIL import Image

    case = C.get_case("squarespike")
    bump = case.vertices.copy()
    bump[:, 2] += 0.3 * np.exp(-((bump[:, :2] - 0.5) ** 2).sum(1) / 0.02)
    np.save(R.vertices_file(tmp_path, "squarespike", "ours"), bump)
    np.save(R.vertices_file(tmp_path, "squarespike", "arap"), bump)
    np.save(R.vertices_file(tmp_path, "squarespike", "shapeop"), bump[:10])   # wrong shape
    size = 40
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "render.py"), "--cases",
                           "squarespike", "--results", str(tmp_path), "--size", str(size),
                           "--samples", "1", "--threads", "1"],
                          capture_output=True, text=True, timeout=120, cwd=str(ROOT))
    assert proc.returncode == 0, proc.stderr[-2000:]
    png = tmp_path / "renders" / "squarespike.png"
    im = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert im.shape == (size + R.LABEL_H, size * len(R.METHODS), 3)
    panels = [im[R.LABEL_H:, k * size:(k + 1) * size] for k in range(len(R.METHODS))]
    grey = np.array([200, 200, 200])
    # rendered panels (rest, ours, arap) are not the flat "not run" grey; the others are
    for k, m in enumerate(R.METHODS):
        flat = np.abs(panels[k] - grey).max(axis=2) == 0
        assert (flat.mean() < 0.5) == (m in ("rest", "ours", "arap")), m
    assert not np.array_equal(panels[0], panels[1])          # rest and ours differ
    assert np.array_equal(panels[1], panels[2])              # same shape, same picture
    assert im[:R.LABEL_H].min() < 100                         # label text drawn
