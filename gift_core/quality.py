"""Quality of generated goals against the GT goal.

- Appearance: PSNR, SSIM, and MobileNetV2 feature cosine.
- Placement (task-relevant): where the goal puts the task's objects. Tabletop objects have one colour each
  (gift_core/sim/tabletop/scene.py COLORS); every pixel is given the nearest colour of the scene's palette
  (the object colours and every other colour the scene's MJCF names) in chromaticity, and an object's
  centroid is that of its colour's largest connected region. Per triple: each object visible in the GT goal
  has a centroid error in pixels (an object missing from the generated goal counts as the image side); for
  move_near and stack, whether the object that moved most (first frame -> goal, by more than the tolerance)
  is the one the instruction names first; and whether every object is within TOLERANCE_FRACTION of the side.
- Functional: how much of the GT goal's information a source's goal carries for a GIFT policy,
  (err_shuffled - err_source) / (err_shuffled - err_gt) from held-out action errors (gift_core.goal_info).
Intervals are percentile bootstraps over the held-out triples (gift_core.stats' resamples and seed).
"""

from __future__ import annotations

import dataclasses
import re
import textwrap
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from gift_core import stats  # noqa: E402
from gift_core.atomic import write_file  # noqa: E402
from gift_core.stats import Interval  # noqa: E402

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


# ---- placement: where the goal puts the task's objects ----

MIN_BRIGHTNESS = 0.25            # r + g + b (each in [0, 1]) below this is shadow: never an object pixel
CHROMA_TOLERANCE = 0.1           # an object pixel lies this close (chromaticity) to its object's colour
MIN_AREA_FRACTION = 1 / 4096     # smallest region counted as an object (4 px at 128 px)
TOLERANCE_FRACTION = 1 / 16      # "within tolerance": centroid error <= this fraction of the side (8 px at 128)
MOVED_TASKS = ("move_near", "stack")   # two objects, the instruction names the one that moves


@dataclass(frozen=True)
class Palette:
    objects: dict[str, tuple[float, float, float]]   # colour name -> rgb in [0, 1]: one task object each
    background: tuple[tuple[float, float, float], ...]   # every other colour the scene shows


_RGB_ATTRIBUTE = re.compile(r'\b(?:rgba|rgb1|rgb2)="([0-9.eE+-]+) ([0-9.eE+-]+) ([0-9.eE+-]+)')


@cache
def tabletop_palette() -> Palette:
    """The object colours and every other colour of every tabletop family's scene (its MJCF's rgba / texture
    colours, and the distractors'), so a new family's fixtures are read from its scene, not listed here."""
    from gift_core.sim.tabletop import scene
    from gift_core.sim.tabletop.tasks import FAMILIES

    colours = set(scene.DISTRACTOR_COLORS.values())
    for family in FAMILIES.values():
        xml = scene.build_scene_xml(family.layout, False, 64)
        colours |= {tuple(float(v) for v in m.groups()) for m in _RGB_ATTRIBUTE.finditer(xml)}
    objects = dict(scene.COLORS)
    return Palette(objects, tuple(sorted(colours - set(objects.values()))))


PALETTES = {"tabletop": tabletop_palette}


def _chromaticity(rgb: np.ndarray) -> np.ndarray:
    return rgb / np.maximum(rgb.sum(axis=-1, keepdims=True), 1e-6)


def object_centroids(image: np.ndarray, palette: Palette) -> dict[str, tuple[float, float]]:
    """Pixel centroid (x, y) of each palette object visible in a uint8 (H, W, 3) image."""
    from scipy import ndimage

    rgb = image.astype(np.float64) / 255.0
    colours = np.array(list(palette.objects.values()) + list(palette.background))
    distance = np.linalg.norm(_chromaticity(rgb)[:, :, None] - _chromaticity(colours)[None, None], axis=-1)
    nearest, closest = distance.argmin(axis=-1), distance.min(axis=-1)
    lit = rgb.sum(axis=-1) > MIN_BRIGHTNESS
    min_area = max(1, round(MIN_AREA_FRACTION * image.shape[0] * image.shape[1]))
    centroids = {}
    for k, name in enumerate(palette.objects):
        mask = (nearest == k) & (closest < CHROMA_TOLERANCE) & lit
        labels, count = ndimage.label(mask, structure=np.ones((3, 3)))
        if not count:
            continue
        sizes = ndimage.sum(mask, labels, range(1, count + 1))
        if sizes.max() >= min_area:
            y, x = ndimage.center_of_mass(labels == int(sizes.argmax()) + 1)
            centroids[name] = (float(x), float(y))
    return centroids


def named_object(instruction: str, palette: Palette) -> str | None:
    """The object the instruction names first (the one to move: "stack the red cube on the blue cube")."""
    found = [(m.start(), name) for name in palette.objects for m in re.finditer(rf"\b{name}\b", instruction)]
    return min(found)[1] if found else None


def _distance(a: tuple[float, float], b: tuple[float, float]) -> float:
    return float(np.hypot(a[0] - b[0], a[1] - b[1]))


def placement(first: np.ndarray, goal: np.ndarray, gt_goal: np.ndarray, instruction: str, task: str,
              palette: Palette) -> dict:
    """One triple's placement record: the objects' centroids and errors (see the module docstring)."""
    side = gt_goal.shape[0]
    at_first, at_goal, at_gt = (object_centroids(image, palette) for image in (first, goal, gt_goal))
    errors = {name: min(side, _distance(at_goal[name], xy)) if name in at_goal else float(side)
              for name, xy in at_gt.items()}
    target = named_object(instruction, palette)
    record = {"task": task, "target": target, "errors": errors, "gt": at_gt, "goal": at_goal,
              "within": bool(errors) and max(errors.values()) <= TOLERANCE_FRACTION * side}
    if task in MOVED_TASKS:   # an object moved if its centroid travelled more than the tolerance
        moved = {name: _distance(at_goal[name], xy) for name, xy in at_first.items() if name in at_goal}
        most = max(moved, key=moved.get) if moved else None
        record["moved_named"] = most == target and moved[most] > TOLERANCE_FRACTION * side
    return record


def bootstrap_mean(values, groups: list[str] | None = None, resamples: int = stats.BOOTSTRAP_RESAMPLES,
                   seed: int = stats.BOOTSTRAP_SEED) -> Interval:
    """Mean of per-triple values (nan: none for that triple) with its percentile-bootstrap 95% interval over
    triples; with `groups` (each triple's task) the mean over groups of each group's mean, resampled per group."""
    values = np.asarray(values, dtype=np.float64)
    groups = ["" for _ in values] if groups is None else groups
    rng = np.random.default_rng(seed)
    members = [np.array([i for i, g in enumerate(groups) if g == group and np.isfinite(values[i])])
               for group in dict.fromkeys(groups)]
    members = [m for m in members if len(m)]
    if not members:
        return Interval(float("nan"), float("nan"), float("nan"))
    estimate = float(np.mean([values[m].mean() for m in members]))
    samples = np.mean([values[m[rng.integers(0, len(m), size=(resamples, len(m)))]].mean(axis=1)
                       for m in members], axis=0)
    return stats.percentile_interval(estimate, samples)


def _cell(interval: Interval) -> dict:
    return dataclasses.asdict(interval)


def placement_summary(records: list[dict], side: int) -> dict:
    """Means over triples with intervals: the named object's and the other objects' centroid errors (px), the
    mean over tasks of the per-task object error, the fraction within tolerance, and (move_near, stack) the
    fraction whose most-moved object is the named one. Triples with no object visible in the GT goal are skipped."""
    scored = [r for r in records if r["errors"]]
    nan = float("nan")

    def mean_error(r: dict, keep) -> float:
        errors = [e for name, e in r["errors"].items() if keep(name, r["target"])]
        return float(np.mean(errors)) if errors else nan

    tasks = [r["task"] for r in scored]
    every = [mean_error(r, lambda name, target: True) for r in scored]
    moved = [float(r["moved_named"]) for r in scored if "moved_named" in r]
    per_task = {task: float(np.mean([e for e, t in zip(every, tasks) if t == task])) for task in dict.fromkeys(tasks)}
    found = [name in r["goal"] for r in scored for name in r["errors"]]
    return {
        "triples": len(scored), "skipped": len(records) - len(scored), "side_px": side,
        "tolerance_px": TOLERANCE_FRACTION * side,
        "named_error": _cell(bootstrap_mean([r["errors"].get(r["target"], nan) for r in scored])),
        "other_error": _cell(bootstrap_mean([mean_error(r, lambda name, target: name != target) for r in scored])),
        "object_error": _cell(bootstrap_mean(every)),
        "task_mean_error": _cell(bootstrap_mean(every, tasks)),
        "task_error": per_task,
        "within_tolerance": _cell(bootstrap_mean([float(r["within"]) for r in scored])),
        "moved_named": _cell(stats.wilson(int(sum(moved)), len(moved))) if moved else None,
        "found": float(np.mean(found)) if found else nan,
    }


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


def _mark_centroids(ax, record: dict, palette: Palette, generated: bool) -> None:
    """GT centroids as rings; on the generated goal also its own centroids as crosses, joined to the GT's."""
    for name, (x, y) in record["gt"].items():
        colour = palette.objects[name]
        ax.plot(x, y, "o", ms=7, mfc="none", mec=colour, mew=1.6)
        if generated and name in record["goal"]:
            gx, gy = record["goal"][name]
            ax.plot([x, gx], [y, gy], "-", color="white", lw=0.8)
            ax.plot(gx, gy, "x", ms=7, color=colour, mew=2.0)


def save_goal_grid(observations: np.ndarray, goals: np.ndarray, gt_goals: np.ndarray, path: str | Path,
                   instructions: list[str] | None = None, rows: int = 6, title: str = "",
                   tasks: list[str] | None = None, placements: list[dict] | None = None,
                   palette: Palette | None = None) -> Path:
    """A PNG grid, one row per episode: observation | generated goal | GT goal, the episode's task and
    instruction written (wrapped, horizontal) left of its row; with `tasks`, every task has a row. With
    `placements` (and their palette), each object's GT centroid is ringed and the generated one crossed."""
    picked = grid_rows(tasks, len(goals), rows)
    fig, axes = plt.subplots(len(picked), 3, figsize=(8.0, 2.1 * len(picked) + 0.4), squeeze=False,
                             layout="constrained")
    for row, index in enumerate(picked):
        for col, (image, label) in enumerate(zip((observations[index], goals[index], gt_goals[index]),
                                                 ("observation", "generated goal", "GT goal"))):
            ax = axes[row, col]
            ax.imshow(image)
            if placements is not None and col > 0:
                _mark_centroids(ax, placements[index], palette, generated=col == 1)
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


def source_goals(triples, source, seed: int, benchmark: str, setting: str = "visual_matching") -> np.ndarray:
    """One goal per triple from a built GoalSource, seeded as the goals stage seeds it (item_seed)."""
    from gift_core.goals import GoalRequest, item_seed
    from gift_core.sim.base import EpisodeSpec

    requests = []
    for i in range(len(triples)):
        spec = EpisodeSpec(benchmark, triples.tasks[i], setting, triples.seeds[i])
        noise_seed = item_seed(triples.first[i], triples.instructions[i], source.name, seed)
        requests.append(GoalRequest(spec, triples.first[i], triples.instructions[i], noise_seed, triples.last[i]))
    goals = []
    for start in range(0, len(requests), source.batch_size):
        goals += source.generate(requests[start : start + source.batch_size])
    return np.stack(goals)


def measure_edit_quality(triples, sources: list, seed: int, grid_dir: str | Path, benchmark: str,
                         setting: str = "visual_matching", rows: int = 6, reader=None) -> dict[str, dict]:
    """Generate a goal for every held-out triple with each source and score it against the triple's last frame.

    `triples` is gift_core.editor.data.Triples, `sources` built GoalSources, `reader` an optional GoalReader
    on the same triples' episodes (the functional column). Placement is measured where the benchmark has a
    palette (PALETTES). Saves <grid_dir>/<source>.png.
    """
    palette = PALETTES[benchmark]() if benchmark in PALETTES else None
    results = {}
    for source in sources:
        goals = source_goals(triples, source, seed, benchmark, setting)
        results[source.name] = edit_quality(goals, triples.last)
        records = None
        if palette is not None:
            records = [placement(triples.first[i], goals[i], triples.last[i], triples.instructions[i],
                                 triples.tasks[i], palette) for i in range(len(goals))]
            results[source.name]["placement"] = placement_summary(records, triples.last.shape[1])
        if reader is not None:
            results[source.name]["functional"] = reader.functional(goals)
        save_goal_grid(triples.first, goals, triples.last, Path(grid_dir) / f"{source.name}.png",
                       triples.instructions, rows, title=f"{source.name} (seed {seed})", tasks=triples.tasks,
                       placements=records, palette=palette)
    return results


# ---- functional: how much of the GT goal's information a source's goal carries for a GIFT policy ----

class GoalReader:
    """A goal-using policy's held-out action error per episode (gift_core.goal_info's paired errors: one noise
    seed for every condition) with the GT goal, a shuffled same-task goal, and any source's goal images."""

    def __init__(self, policy, episodes: list, features, seed: int = 0, batch_size: int = 256):
        from gift_core.goal_info import frame_goals, shuffled_partners
        from gift_core.train import FrameDataset

        if policy.injector is None:
            raise ValueError("the functional column needs a goal-using policy (one with a goal injector)")
        policy.eval()
        self.policy, self.episodes, self.features, self.seed, self.batch_size = policy, episodes, features, seed, batch_size
        self.owner = torch.repeat_interleave(torch.arange(len(episodes)), features.episode_lengths)
        data = FrameDataset(episodes, features, policy.config.chunk_size)
        self.gt = self._per_episode(data, data.goal_index)
        self.shuffled = self._per_episode(data, frame_goals(features, shuffled_partners([e.task for e in episodes])))

    def _per_episode(self, data, goal_frames: torch.Tensor) -> np.ndarray:
        from gift_core.goal_info import condition_errors

        errors, _ = condition_errors(self.policy, data, goal_frames, self.seed, self.batch_size)
        sums = torch.zeros(len(self.episodes), dtype=torch.float64).index_add_(0, self.owner, errors.double())
        return (sums / self.features.episode_lengths.double()).numpy()

    def errors(self, goals: np.ndarray) -> np.ndarray:
        """Per-episode error with goals[e] (uint8 (E, H, W, 3)) as every frame's goal in episode e."""
        from gift_core.encoders import encode_images
        from gift_core.train import FrameDataset

        cached = self.features.image_features
        extended = dataclasses.replace(self.features, image_features=torch.cat([cached, encode_images(goals).to(cached.dtype)]))
        data = FrameDataset(self.episodes, extended, self.policy.config.chunk_size)
        return self._per_episode(data, len(cached) + self.owner)

    def functional(self, goals: np.ndarray) -> dict:
        return functional_summary(self.errors(goals), self.gt, self.shuffled)


def functional_score(source: np.ndarray, gt: np.ndarray, shuffled: np.ndarray) -> float:
    """(err_shuffled - err_source) / (err_shuffled - err_gt) of the mean errors: 1 for the GT goal, 0 for a
    shuffled one; nan where the shuffled goal is no worse than the GT goal (the policy does not read goals)."""
    gap = shuffled.mean() - gt.mean()
    return float((shuffled.mean() - source.mean()) / gap) if gap > 0 else float("nan")


def functional_summary(source: np.ndarray, gt: np.ndarray, shuffled: np.ndarray,
                       resamples: int = stats.BOOTSTRAP_RESAMPLES, seed: int = stats.BOOTSTRAP_SEED) -> dict:
    """The functional score with its paired bootstrap 95% interval over episodes, and the three mean errors."""
    estimate = functional_score(source, gt, shuffled)
    index = np.random.default_rng(seed).integers(0, len(gt), size=(resamples, len(gt)))
    s, g, x = shuffled[index].mean(axis=1), gt[index].mean(axis=1), source[index].mean(axis=1)
    valid = s - g > 0
    samples = (s - x)[valid] / (s - g)[valid]
    interval = (stats.percentile_interval(estimate, samples) if np.isfinite(estimate) and len(samples)
                else Interval(estimate, float("nan"), float("nan")))
    return {**_cell(interval), "err_source": float(source.mean()), "err_gt": float(gt.mean()),
            "err_shuffled": float(shuffled.mean()), "episodes": len(gt)}
