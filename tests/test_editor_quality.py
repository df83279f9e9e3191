"""Edit-quality metrics (PSNR, SSIM, MobileNetV2 feature cosine) and the per-source goal grids."""

import numpy as np
import pytest
from PIL import Image

from gift_core.editor.sources import SourceContext, build_source
from gift_core.quality import edit_quality, measure_edit_quality, psnr, save_goal_grid, ssim
from editor_helpers import scene, synthetic_triples, tiny_params


def test_psnr_and_ssim_basic_properties():
    a = np.stack([scene(10, 10, "red"), scene(40, 60, "blue")])
    noise = np.random.default_rng(0).normal(0, 10, a.shape)
    b = np.clip(a + noise, 0, 255).astype(np.uint8)
    c = np.clip(a + 4 * noise, 0, 255).astype(np.uint8)
    assert np.all(np.isinf(psnr(a, a)))
    mse = ((a.astype(float) - b) ** 2).mean(axis=(1, 2, 3))
    np.testing.assert_allclose(psnr(a, b), 10 * np.log10(255**2 / mse))
    np.testing.assert_allclose(ssim(a, a), 1.0)
    assert np.all(ssim(a, b) < 1.0) and np.all(ssim(a, c) < ssim(a, b))
    with pytest.raises(ValueError, match="uint8"):
        psnr(a, a[:1])


@pytest.mark.slow
def test_edit_quality_and_grids_by_source(tmp_path):
    triples = synthetic_triples(4)
    context = SourceContext(editor=tiny_params())
    sources = [build_source("gt", context), build_source("degraded", context)]
    results = measure_edit_quality(triples, sources, 42, tmp_path, "tabletop", rows=3)
    assert results["gt"]["ssim"] == pytest.approx(1.0) and results["gt"]["feature_cosine"] == pytest.approx(1.0)
    assert results["gt"]["psnr"] == float("inf")
    degraded = results["degraded"]
    assert degraded["ssim"] < 0.9 and degraded["feature_cosine"] < 0.99 and 5 < degraded["psnr"] < 40
    grid = np.asarray(Image.open(tmp_path / "degraded.png"))
    assert grid.shape[0] > grid.shape[1] / 3  # three rows of three panels
    moved = edit_quality(triples.first, triples.last)  # the observation itself, as a "goal"
    assert moved["feature_cosine"] < 1.0


def test_goal_grid_writes_rows(tmp_path):
    images = np.stack([scene(10 * i, 10, "green") for i in range(4)])
    path = save_goal_grid(images, images, images, tmp_path / "g.png", ["a", "b", "c", "d"], rows=2, title="t")
    assert Image.open(path).size[1] < Image.open(save_goal_grid(images, images, images, tmp_path / "h.png",
                                                                rows=4)).size[1]


def test_goal_grid_covers_every_task():
    from gift_core.quality import grid_rows

    tasks = ["pick"] * 5 + ["move_near"] * 5 + ["drawer", "stack", "stack"]
    assert sorted(tasks[i] for i in grid_rows(tasks, len(tasks), 6)) == sorted(
        ["pick", "pick", "move_near", "move_near", "drawer", "stack"])
    assert {tasks[i] for i in grid_rows(tasks, len(tasks), 2)} == {"pick", "move_near", "drawer", "stack"}
    assert grid_rows(None, 13, 6) == list(range(6))
