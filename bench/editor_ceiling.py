# bench: diagnostic: reads a finished pipeline or trains for long, so `make bench` skips it; run it by hand
"""How well could the embedded editor place objects at all? Placement ceilings on the held-out triples (issue #22).

The edit-quality stage scores each goal source by where the task's objects are against the GT goal
(gift_core.quality.placement). This asks the same of goals no editor could beat:
  first frame      the observation itself as the goal (an editor that changes nothing);
  resized          the GT goal down to editor.resolution and back up (the panel's pixels);
  vae round trip   the GT goal through the trained editor's VAE at editor.resolution (its latent space);
and, from the repo's metrics/edit_quality/quality.json, what the sources reached. If the VAE round trip is far
from the tolerance, no transformer or LoRA recipe can reach it through this VAE.

Needs a repository where `make pipeline` trained the editor (models/editor/base) and ran split; nothing in it
changes. Run from that repository's root:

    python /path/to/gift/bench/editor_ceiling.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from gift_core import paths  # noqa: E402
from gift_core.config import load_params  # noqa: E402
from gift_core.editor.data import load_triples  # noqa: E402
from gift_core.editor.diptych import resize, to_tensor, to_uint8  # noqa: E402
from gift_core.editor.pipeline import load_pipeline  # noqa: E402
from gift_core.quality import placement, placement_summary, tabletop_palette  # noqa: E402


def resized(image: np.ndarray, side: int) -> np.ndarray:
    return resize(resize(image, side), image.shape[0])


@torch.no_grad()
def vae_round_trip(vae, image: np.ndarray, side: int) -> np.ndarray:
    x = to_tensor(resize(image, side)[None]).to(vae.dtype)
    return resize(to_uint8(vae.decode(vae.encode(x).latent_dist.mode()).sample)[0], image.shape[0])


def cell(c: dict, scale: float = 1.0) -> str:
    """An interval (gift_core.quality's estimate / low / high) as 'estimate [low, high]'."""
    return f"{c['estimate'] * scale:.1f} [{c['low'] * scale:.1f}, {c['high'] * scale:.1f}]"


def row(name: str, summary: dict) -> str:
    return (f"| {name} | {cell(summary['task_mean_error'])} | {cell(summary['within_tolerance'], 100)} | "
            f"{100 * summary['found']:.0f} |")


def main() -> None:
    params = load_params()
    benchmark, side = params.goal_quality.benchmark, params.editor.resolution
    triples = load_triples(paths.split_dir(benchmark), "eval")
    palette = tabletop_palette()
    vae = load_pipeline(paths.editor_base_dir(), params.editor.dtype).vae
    candidates = {"first frame": lambda i: triples.first[i],
                  f"GT resized to {side} px": lambda i: resized(triples.last[i], side),
                  f"GT through the VAE at {side} px": lambda i: vae_round_trip(vae, triples.last[i], side)}
    print(f"{len(triples)} held-out {benchmark} triples, {triples.last.shape[1]} px; tolerance "
          f"{placement_summary([], triples.last.shape[1])['tolerance_px']:.1f} px\n")
    print("| goal | task-mean centroid error (px) | within tolerance (%) | objects found (%) |")
    print("| --- | --- | --- | --- |")
    for name, goal in candidates.items():
        records = [placement(triples.first[i], goal(i), triples.last[i], triples.instructions[i], triples.tasks[i],
                             palette) for i in range(len(triples))]
        print(row(name, placement_summary(records, triples.last.shape[1])))
    measured = paths.metrics_path("edit_quality", "quality")
    if measured.exists():
        for name, result in json.loads(measured.read_text()).items():
            if result.get("placement"):
                print(row(f"{name} (edit_quality stage)", result["placement"]))


if __name__ == "__main__":
    main()
