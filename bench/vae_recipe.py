# bench: diagnostic: reads a finished pipeline or trains for long, so `make bench` skips it; run it by hand
"""Which training recipe lets the embedded editor's VAE keep the tabletop objects? (issue #22)

bench/editor_ceiling.py showed that the pipeline's VAE loses most objects: the GT goal through it keeps 29%
of them. This trains fresh VAEs (the editor's own class and loop, gift_core.editor.pretrain.train_vae) under
several recipes and scores the GT goals of *validation* triples through each, with the edit-quality stage's
placement metric (gift_core.quality). Validation triples are every `--every`-th tabletop train triple of each
task; their episodes are left out of every recipe's training frames. The held-out (eval) triples are scored
only with `--held-out`, once a recipe is chosen.

Recipes vary, one at a time from the pipeline's (first and last frames of every benchmark's train triples,
editor.pretrain.vae_steps, constant lr):
  frames     "triples" (first + last frame) or "episodes" (every frame of the train episodes);
  data       "all" benchmarks or "tabletop" alone;
  steps, lr, schedule ("constant" | "cosine"), crop (train on random crop x crop windows), blocks (the VAE's channel widths; one downsampling per block
  after the first), latent_channels.

Needs a repository where `make pipeline` ran the split (data/split, data/datasets); nothing in it changes.
Each recipe runs in its own process with `--threads` torch threads (1), `--jobs` at once; results land in --out as JSON
(one file per recipe, kept across runs: delete one to rerun it). Run from that repository's root:

    python /path/to/gift/bench/vae_recipe.py --jobs 2 [--recipes pipeline,episodes] [--held-out]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from editor_ceiling import cell, vae_round_trip  # noqa: E402
from gift_core import paths  # noqa: E402
from gift_core.config import load_params  # noqa: E402

RECIPES = {
    "pipeline": {},
    "tabletop_only": {"data": "tabletop"},
    "episodes": {"frames": "episodes"},
    "cosine": {"schedule": "cosine"},
    "steps_3000": {"steps": 3000},
    "wide": {"blocks": (16, 32, 64)},
    "episodes_cosine": {"frames": "episodes", "schedule": "cosine"},
    "episodes_cosine_3000": {"frames": "episodes", "schedule": "cosine", "steps": 3000},
    "latent_16": {"latent_channels": 16},
    "scale_2": {"blocks": (16, 32)},
    "episodes_scale_2": {"frames": "episodes", "blocks": (16, 32)},
    "crop_32_4000": {"crop": 32, "steps": 4000},
    "lr_3e-3": {"lr": 3e-3},
    "crop_32_12000": {"crop": 32, "steps": 12000},
    "steps_6000": {"steps": 6000},
}


def validation_rows(tasks: list[str], every: int) -> list[int]:
    """Every `every`-th triple of each task (in split order)."""
    seen: dict[str, int] = {}
    rows = []
    for i, task in enumerate(tasks):
        if seen.get(task, 0) % every == every - 1:
            rows.append(i)
        seen[task] = seen.get(task, 0) + 1
    return rows


def training_frames(recipe: dict, params, held_back: set[int], side: int) -> np.ndarray:
    from gift_core.data.dataset import load_episodes
    from gift_core.editor.data import load_triples
    from gift_core.editor.diptych import resize

    benchmarks = ["tabletop"] if recipe.get("data") == "tabletop" else params.benchmarks
    frames = []
    for benchmark in benchmarks:
        triples = load_triples(paths.split_dir(benchmark), "train")
        keep = [i for i in range(len(triples)) if not (benchmark == "tabletop" and i in held_back)]
        if recipe.get("frames", "triples") == "triples":
            frames += [triples.first[i] for i in keep] + [triples.last[i] for i in keep]
        else:
            episodes = load_episodes(paths.dataset_dir(benchmark), [triples.episode_indices[i] for i in keep])
            frames += [image for episode in episodes for image in episode.images]
    return np.stack([resize(f, side) for f in frames])


def run_recipe(name: str, out_dir: str, every: int, held_out: bool, threads: int = 1) -> dict:
    import torch

    from gift_core.editor.data import load_triples
    from gift_core.editor.embedded import LATENT_CHANNELS, VAE_BLOCKS, tiny_vae
    from gift_core.editor.pretrain import train_vae
    from gift_core.quality import placement, placement_summary, tabletop_palette

    torch.set_num_threads(threads)
    params = load_params()
    recipe = RECIPES[name]
    side, pretrain = params.editor.resolution, params.editor.pretrain
    train = load_triples(paths.split_dir("tabletop"), "train")
    validation = validation_rows(train.tasks, every)
    frames = training_frames(recipe, params, set(validation), side)
    torch.manual_seed(params.seed)
    vae = tiny_vae(tuple(recipe.get("blocks", VAE_BLOCKS)), recipe.get("latent_channels", LATENT_CHANNELS))
    start = time.process_time()
    steps = recipe.get("steps", pretrain.vae_steps)
    fit = train_vae(vae, frames, steps, pretrain.batch_size, recipe.get("lr", pretrain.lr),
                    torch.Generator().manual_seed(params.seed), recipe.get("schedule", "constant"), recipe.get("crop"))
    result = {"recipe": recipe, "steps": steps, "training_frames": len(frames), **fit,
              "train_cpu_s": time.process_time() - start}
    palette = tabletop_palette()
    parts = {"validation": (train, validation)}
    if held_out:
        held = load_triples(paths.split_dir("tabletop"), "eval")
        parts["held_out"] = (held, list(range(len(held))))
    for part, (triples, rows) in parts.items():
        records = [placement(triples.first[i], vae_round_trip(vae, triples.last[i], side), triples.last[i],
                             triples.instructions[i], triples.tasks[i], palette) for i in rows]
        result[part] = placement_summary(records, triples.last.shape[1])
    Path(out_dir, f"{name}.json").write_text(json.dumps(result, indent=1))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipes", default=",".join(RECIPES), help=f"comma-separated, of {list(RECIPES)}")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="torch threads per recipe")
    parser.add_argument("--every", type=int, default=5, help="every n-th train triple per task is validation")
    parser.add_argument("--held-out", action="store_true", help="also score the held-out triples")
    parser.add_argument("--out", default="bench_vae_recipe")
    args = parser.parse_args()
    names = args.recipes.split(",")
    unknown = [n for n in names if n not in RECIPES]
    if unknown:
        parser.error(f"unknown recipes {unknown}; valid: {list(RECIPES)}")
    out = Path(args.out)
    out.mkdir(exist_ok=True)
    todo = [n for n in names if not (out / f"{n}.json").exists()]
    context = multiprocessing.get_context("forkserver")
    with context.Pool(args.jobs, maxtasksperchild=1) as pool:
        for _ in pool.starmap(run_recipe, [(n, str(out), args.every, args.held_out, args.threads) for n in todo]):
            pass
    parts = ["validation"] + (["held_out"] if args.held_out else [])
    print("| recipe | training frames | steps | VAE PSNR (train, dB) | CPU s | "
          + " | ".join(f"{p}: task-mean error (px) | {p}: within tolerance (%) | {p}: found (%)" for p in parts)
          + " |")
    print("| --- " * (5 + 3 * len(parts)) + "|")
    for name in names:
        r = json.loads((out / f"{name}.json").read_text())
        cols = [f"{cell(r[p]['task_mean_error'])} | {cell(r[p]['within_tolerance'], 100)} | {100 * r[p]['found']:.0f}"
                for p in parts if p in r]
        print(f"| {name} | {r['training_frames']} | {r['steps']} | {r['vae_psnr']:.1f} | {r['train_cpu_s']:.0f} | "
              + " | ".join(cols) + " |")


if __name__ == "__main__":
    main()
