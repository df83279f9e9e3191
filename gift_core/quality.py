"""Edit quality of generated goals against the GT goal: PSNR, SSIM, and MobileNetV2 feature cosine."""

from __future__ import annotations

import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from gift_core.atomic import write_file  # noqa: E402

SSIM_WINDOW, SSIM_SIGMA = 11, 1.5
SSIM_C1, SSIM_C2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2


def _check_pair(a: np.ndarray, b: np.ndarray) -> None:
    if a.shape != b.shape or a.dtype != np.uint8 or b.dtype != np.uint8 or a.ndim != 4:
        raise ValueError(f"expected two uint8 (N, H, W, 3) batches of one shape, got {a.dtype}{a.shape} "
                         f"and {b.dtype}{b.shape}")


def psnr(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-image PSNR in dB of uint8 (N, H, W, 3) batches (identical images give inf)."""
    _check_pair(a, b)
    mse = ((a.astype(np.float64) - b.astype(np.float64)) ** 2).mean(axis=(1, 2, 3))
    with np.errstate(divide="ignore"):
        return 10.0 * np.log10(255.0**2 / mse)


def ssim(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-image SSIM (Wang et al. 2004: 11x11 Gaussian window, sigma 1.5, per channel, averaged)."""
    _check_pair(a, b)
    x = torch.from_numpy(a).permute(0, 3, 1, 2).double()
    y = torch.from_numpy(b).permute(0, 3, 1, 2).double()
    coords = torch.arange(SSIM_WINDOW, dtype=torch.float64) - SSIM_WINDOW // 2
    g = torch.exp(-(coords**2) / (2 * SSIM_SIGMA**2))
    g = g / g.sum()
    window = (g[:, None] * g[None, :]).expand(3, 1, SSIM_WINDOW, SSIM_WINDOW)
    blur = lambda z: F.conv2d(z, window, groups=3)  # noqa: E731  (valid region only)
    mu_x, mu_y = blur(x), blur(y)
    var_x, var_y, cov = blur(x * x) - mu_x**2, blur(y * y) - mu_y**2, blur(x * y) - mu_x * mu_y
    index = ((2 * mu_x * mu_y + SSIM_C1) * (2 * cov + SSIM_C2)) / (
        (mu_x**2 + mu_y**2 + SSIM_C1) * (var_x + var_y + SSIM_C2))
    return index.mean(dim=(1, 2, 3)).numpy()


def feature_cosine(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-image cosine similarity of the frozen MobileNetV2 feature maps (gift_core.encoders)."""
    from gift_core.encoders import encode_images

    _check_pair(a, b)
    return F.cosine_similarity(encode_images(a).flatten(1), encode_images(b).flatten(1), dim=1).numpy()


def edit_quality(goals: np.ndarray, gt_goals: np.ndarray) -> dict[str, float]:
    """Mean PSNR (finite values), SSIM and feature cosine of generated goals against GT goals."""
    values = psnr(goals, gt_goals)
    finite = values[np.isfinite(values)]
    return {"psnr": float(finite.mean()) if len(finite) else float("inf"),
            "ssim": float(ssim(goals, gt_goals).mean()),
            "feature_cosine": float(feature_cosine(goals, gt_goals).mean()), "n": int(len(goals))}


def grid_rows(tasks: list[str] | None, count: int, rows: int) -> list[int]:
    """Which episodes a grid shows: round-robin over the tasks (first-appearance order) so every task has a
    row, `rows` rows or one per task if there are more tasks; the first `rows` episodes without tasks."""
    if not tasks:
        return list(range(min(rows, count)))
    by_task: dict[str, list[int]] = {}
    for i, task in enumerate(tasks[:count]):
        by_task.setdefault(task, []).append(i)
    picked, depth = [], 0
    while len(picked) < min(max(rows, len(by_task)), count):
        picked += [group[depth] for group in by_task.values() if depth < len(group)]
        depth += 1
    return sorted(picked[:max(rows, len(by_task))])


def save_goal_grid(observations: np.ndarray, goals: np.ndarray, gt_goals: np.ndarray, path: str | Path,
                   instructions: list[str] | None = None, rows: int = 6, title: str = "",
                   tasks: list[str] | None = None) -> Path:
    """A PNG grid, one row per episode: observation | generated goal | GT goal, the episode's task and
    instruction written (wrapped, horizontal) left of its row; with `tasks`, every task has a row."""
    picked = grid_rows(tasks, len(goals), rows)
    fig, axes = plt.subplots(len(picked), 3, figsize=(8.0, 2.1 * len(picked) + 0.4), squeeze=False,
                             layout="constrained")
    for row, index in enumerate(picked):
        for col, (image, label) in enumerate(zip((observations[index], goals[index], gt_goals[index]),
                                                 ("observation", "generated goal", "GT goal"))):
            ax = axes[row, col]
            ax.imshow(image)
            ax.set_xticks([]), ax.set_yticks([])
            if row == 0:
                ax.set_title(label, fontsize=10)
        label = [tasks[index]] if tasks else []
        label += textwrap.wrap(instructions[index], 24) if instructions else []
        if label:
            axes[row, 0].set_ylabel("\n".join(label), fontsize=9, rotation=0, ha="right", va="center", labelpad=8)
    if title:
        fig.suptitle(title, fontsize=11)
    path = Path(path)
    write_file(path, lambda tmp: fig.savefig(tmp, dpi=100, format="png", bbox_inches="tight"))
    plt.close(fig)
    return path


def measure_edit_quality(triples, sources: list, seed: int, grid_dir: str | Path, benchmark: str,
                         setting: str = "visual_matching", rows: int = 6) -> dict[str, dict]:
    """Generate a goal for every held-out triple with each source and score it against the triple's last frame.

    `triples` is gift_core.editor.data.Triples, `sources` built GoalSources. Saves <grid_dir>/<source>.png.
    """
    from gift_core.goals import GoalRequest, cache_key, item_seed
    from gift_core.sim.base import EpisodeSpec

    results = {}
    for source in sources:
        identity, requests = source.identity(), []
        for i in range(len(triples)):
            key = cache_key(triples.first[i], triples.instructions[i], source.name, seed, identity)
            spec = EpisodeSpec(benchmark, triples.tasks[i], setting, triples.seeds[i])
            requests.append(GoalRequest(spec, triples.first[i], triples.instructions[i], item_seed(key),
                                        triples.last[i]))
        goals = []
        for start in range(0, len(requests), source.batch_size):
            goals += source.generate(requests[start : start + source.batch_size])
        goals = np.stack(goals)
        results[source.name] = edit_quality(goals, triples.last)
        save_goal_grid(triples.first, goals, triples.last, Path(grid_dir) / f"{source.name}.png",
                       triples.instructions, rows, title=f"{source.name} (seed {seed})", tasks=triples.tasks)
    return results
