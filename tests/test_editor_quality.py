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
    placed = results["gt"]["placement"]     # the synthetic blocks are near the scene's red, green and blue
    assert placed["within_tolerance"]["estimate"] == 1.0 and placed["named_error"]["estimate"] == 0.0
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


# ---- placement: colour segmentation of the tabletop objects ----

from gift_core.quality import (TOLERANCE_FRACTION, bootstrap_mean, named_object, object_centroids,  # noqa: E402
                               placement, placement_summary, tabletop_palette)
from gift_core.sim.tabletop import scene as tabletop_scene  # noqa: E402

SIDE = 128


def tabletop_like(objects: dict[str, tuple[int, int]], shade: float = 0.8) -> np.ndarray:
    """The canonical table colour with a 9 px square per object colour at (x, y) (top-left), dimmed by `shade`
    as the renderer's lighting dims it; the gripper's grey and the plate's white as clutter."""
    image = np.zeros((SIDE, SIDE, 3))
    image[:] = tabletop_scene.CANONICAL_TABLE[:3]
    image[10:40, 55:70] = (0.55, 0.56, 0.6)        # hand
    image[90:110, 5:30] = (0.97, 0.97, 0.95)       # plate
    for name, (x, y) in objects.items():
        image[y : y + 9, x : x + 9] = tabletop_scene.COLORS[name]
    return np.clip(image * shade * 255, 0, 255).round().astype(np.uint8)


def test_centroids_of_the_scene_colours():
    palette = tabletop_palette()
    assert set(palette.objects) == set(tabletop_scene.COLORS)
    assert tabletop_scene.CANONICAL_TABLE[:3] in palette.background    # read from the scene's MJCF
    found = object_centroids(tabletop_like({"red": (20, 60), "blue": (100, 30)}), palette)
    assert set(found) == {"red", "blue"}
    assert found["red"] == pytest.approx((24.0, 64.0)) and found["blue"] == pytest.approx((104.0, 34.0))
    assert named_object("stack the yellow cube on the green cube", palette) == "yellow"
    assert named_object("open the left drawer", palette) is None


def test_placement_measures_known_offsets():
    palette = tabletop_palette()
    first = tabletop_like({"red": (20, 60), "blue": (100, 30)})
    gt = tabletop_like({"red": (60, 60), "blue": (100, 30)})       # the red cube moved 40 px right
    instruction = "move the red cube near the blue can"
    exact = placement(first, gt, gt, instruction, "move_near", palette)
    assert exact["errors"] == {"red": 0.0, "blue": 0.0} and exact["within"] and exact["moved_named"]
    near = placement(first, tabletop_like({"red": (63, 64), "blue": (100, 30)}, shade=0.6), gt, instruction,
                     "move_near", palette)                          # 3-4-5 px off, darker light
    assert near["errors"]["red"] == pytest.approx(5.0) and near["errors"]["blue"] == pytest.approx(0.0)
    assert near["within"] and 5.0 <= TOLERANCE_FRACTION * SIDE
    wrong = placement(first, tabletop_like({"red": (20, 60), "blue": (60, 60)}), gt, instruction, "move_near",
                      palette)                                      # the blue can moved instead
    assert wrong["errors"]["red"] == pytest.approx(40.0) and wrong["errors"]["blue"] == pytest.approx(50.0)
    assert not wrong["within"] and not wrong["moved_named"]
    copy = placement(first, first, gt, instruction, "move_near", palette)    # a copy of the first frame
    assert copy["errors"]["red"] == pytest.approx(40.0) and not copy["within"]
    assert not copy["moved_named"]                                  # nothing moved: not "the named one moved"
    missing = placement(first, tabletop_like({"blue": (100, 30)}), gt, instruction, "move_near", palette)
    assert missing["errors"]["red"] == SIDE and "red" not in missing["goal"]

    summary = placement_summary([exact, near, wrong, copy], SIDE)
    assert summary["triples"] == 4 and summary["tolerance_px"] == TOLERANCE_FRACTION * SIDE
    assert summary["named_error"]["estimate"] == pytest.approx((0 + 5 + 40 + 40) / 4)
    assert summary["within_tolerance"]["estimate"] == pytest.approx(0.5)
    assert summary["moved_named"]["estimate"] == pytest.approx(0.5)
    interval = summary["object_error"]
    assert interval["low"] <= interval["estimate"] <= interval["high"]


def test_bootstrap_mean_by_group_weights_tasks_equally():
    values = [1.0, 1.0, 1.0, 5.0, float("nan")]
    assert bootstrap_mean(values).estimate == pytest.approx(2.0)
    assert bootstrap_mean(values, ["a", "a", "a", "b", "b"]).estimate == pytest.approx(3.0)


# ---- functional: (err_shuffled - err_source) / (err_shuffled - err_gt) of a GIFT policy ----

def colour_decides_action(n: int, seed: int):
    """Episodes of one task whose action (0.8 * z) is set by z = +-1, which only the goal frame shows (a red
    or a blue block); the other frames show the block grey. Images are real frames for the frozen encoder."""
    from gift_core.data.episodes import Episode

    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(n):
        z = float(rng.choice([-1.0, 1.0]))
        images = np.stack([scene(int(rng.integers(20, 60)), int(rng.integers(20, 60)), "green", 64)
                           for _ in range(3)] + [scene(30, 30, "red" if z > 0 else "blue", 64)])
        actions = np.full((4, 7), 0.8 * z, np.float32) + 0.02 * rng.normal(size=(4, 7)).astype(np.float32)
        episodes.append(Episode(images, rng.normal(size=(4, 8)).astype(np.float32), actions, "push the block",
                                "push", True, seed=i))
    return episodes


@pytest.mark.slow   # a 30-epoch mini-pi0 fine-tune and MobileNet on ~80 frames: ~10 s
def test_functional_is_one_for_gt_and_zero_for_shuffled_goals(tmp_path):
    import torch

    from gift_core.features import encode_episodes
    from gift_core.goal_info import shuffled_partners
    from gift_core.policies import make_policy
    from gift_core.quality import GoalReader
    from gift_core.train import FrameDataset, fit
    from policy_data import SMALL

    train, held_out = colour_decides_action(24, 0), colour_decides_action(8, 1)
    train_features = encode_episodes(train)
    torch.manual_seed(0)
    base = make_policy("mini-pi0", **SMALL)
    base.set_normalization(np.concatenate([e.states for e in train]), np.concatenate([e.actions for e in train]))
    policy = base.with_goal_injection()
    fit(policy, policy.freeze_for_finetune(), FrameDataset(train, train_features, policy.config.chunk_size),
        epochs=30, batch_size=32, lr=2e-3, out_dir=tmp_path, use_goals=True, checkpoint_every=10**6)
    reader = GoalReader(policy, held_out, encode_episodes(held_out))
    assert reader.shuffled.mean() > reader.gt.mean()          # the policy reads its goal
    gt_goals = np.stack([e.images[-1] for e in held_out])
    gt = reader.functional(gt_goals)
    assert gt["estimate"] == pytest.approx(1.0, abs=1e-3) and gt["err_source"] == pytest.approx(gt["err_gt"], abs=1e-4)
    shuffled = reader.functional(gt_goals[shuffled_partners([e.task for e in held_out])])
    assert shuffled["estimate"] == pytest.approx(0.0, abs=1e-3)
    assert shuffled["low"] <= shuffled["estimate"] <= shuffled["high"]
    copy = reader.functional(np.stack([e.images[0] for e in held_out]))   # the first frame: no goal colour
    assert copy["estimate"] < 0.5


def test_edit_quality_table_has_the_task_columns_with_intervals():
    from gift_core.report import edit_quality_table

    cell = lambda e: {"estimate": e, "low": e - 1, "high": e + 1}  # noqa: E731
    placed = {"named_error": cell(12.0), "other_error": cell(3.0), "task_mean_error": cell(7.5),
              "within_tolerance": {"estimate": 0.25, "low": 0.1, "high": 0.4}, "moved_named": None, "tolerance_px": 8.0,
              "found": 0.9}
    quality = {"ours": {"psnr": 21.0, "ssim": 0.7, "feature_cosine": 0.4, "placement": placed,
                        "functional": {"estimate": 0.3, "low": 0.1, "high": 0.5}},
               "gt": {"psnr": float("inf"), "ssim": 1.0, "feature_cosine": 1.0}}
    table = edit_quality_table(quality)
    ours, gt = table.rows
    assert ours[4:] == ["12.0 [11.0, 13.0]", "3.0 [2.0, 4.0]", "7.5 [6.5, 8.5]", "25.0 [10.0, 40.0]", "n/a", "90",
                        "0.30 [0.10, 0.50]"]
    assert gt[4:] == ["n/a"] * 7 and "8 px" in table.note
