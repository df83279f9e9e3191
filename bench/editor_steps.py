# bench: diagnostic: reads a finished pipeline or trains for long, so `make bench` skips it; run it by hand
"""Does the editor's transformer budget move the named object? `ours` on validation triples (issue #22).

bench/vae_recipe.py raised the VAE's ceiling; the pipeline's `ours` goals then kept the objects but never moved
the named one. This pretrains the embedded editor (gift_core.editor.pretrain.train_editor_base, the params'
recipe) on the train triples less the validation ones (every `--every`-th tabletop train triple per task, as
vae_recipe.py picks them), then continues its transformer to each budget of `--transformer-steps` (one run:
the first budget is the pretrain's own, each next one continues the previous with a fresh optimizer), trains
the LoRA on each, and scores `ours` (the pipeline's GoalEditor and settings) on the validation triples with the
placement metric. Checkpoints land in --out and are reused, so a crash loses nothing finished.

Needs a repository where `make pipeline` ran the split; nothing in it changes. Run from its root:

    python /path/to/gift/bench/editor_steps.py --transformer-steps 600,2400
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from gift_core import paths  # noqa: E402
from gift_core.config import load_params  # noqa: E402
from gift_core.editor.data import Triples, load_triples  # noqa: E402
from gift_core.editor.lora import train_editor_lora  # noqa: E402
from gift_core.editor.pipeline import GoalEditor, load_pipeline  # noqa: E402
from gift_core.editor.pretrain import train_editor_base, train_transformer  # noqa: E402
from gift_core.quality import placement, placement_summary, tabletop_palette  # noqa: E402
from editor_ceiling import cell  # noqa: E402
from tasks.editor import train_triples  # noqa: E402
from vae_recipe import validation_rows  # noqa: E402


def subset(triples: Triples, rows: list[int]) -> Triples:
    return Triples(first=triples.first[rows], last=triples.last[rows],
                   instructions=[triples.instructions[i] for i in rows], tasks=[triples.tasks[i] for i in rows],
                   episode_indices=[triples.episode_indices[i] for i in rows], seeds=[triples.seeds[i] for i in rows])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transformer-steps", default="600,2400", help="increasing budgets, comma-separated")
    parser.add_argument("--every", type=int, default=5)
    parser.add_argument("--out", default="bench_editor_steps")
    parser.add_argument("--alpha", type=float, help="override editor.alpha at generation (checkpoints are reused)")
    parser.add_argument("--inject-frac", type=float, help="override editor.inject_frac at generation")
    args = parser.parse_args()
    budgets = [int(b) for b in args.transformer_steps.split(",")]
    if budgets != sorted(set(budgets)):
        parser.error(f"--transformer-steps must increase: {budgets}")
    params = load_params()
    editor = params.editor.model_copy(update={"pretrain": params.editor.pretrain.model_copy(
        update={"transformer_steps": budgets[0]})})
    alpha = editor.alpha if args.alpha is None else args.alpha
    inject_frac = editor.inject_frac if args.inject_frac is None else args.inject_frac
    out = Path(args.out)
    out.mkdir(exist_ok=True)
    tabletop = load_triples(paths.split_dir("tabletop"), "train")
    validation = subset(tabletop, validation_rows(tabletop.tasks, args.every))
    held_back = set(zip(validation.tasks, validation.episode_indices))   # task names differ across benchmarks
    everything = train_triples(params)
    train = subset(everything, [i for i, (t, e) in enumerate(zip(everything.tasks, everything.episode_indices))
                                if (t, e) not in held_back])
    print(f"{len(train)} training triples, {len(validation)} validation triples")
    results_path = out / "results.json"
    palette, results = tabletop_palette(), json.loads(results_path.read_text()) if results_path.exists() else {}
    previous, previous_budget = None, 0
    for budget in budgets:
        base = out / f"base-{budget}"
        start = time.process_time()
        if not (base / "model_index.json").exists():
            if previous is None:
                train_editor_base(train, base, editor, seed=params.seed)
            else:
                pipe = load_pipeline(previous, editor.dtype)
                generator = torch.Generator().manual_seed(params.seed + budget)
                train_transformer(pipe, train, editor.resolution, budget - previous_budget,
                                  editor.pretrain.batch_size, editor.pretrain.lr, editor.guidance_scale, generator)
                pipe.save_pretrained(base)
        lora = out / f"lora-{budget}"
        if not lora.exists():
            train_editor_lora(train, base, lora, editor, seed=params.seed)
        pipe = load_pipeline(base, editor.dtype, lora_dir=lora)
        goal_editor = GoalEditor(pipe, editor.resolution, editor.steps, alpha, inject_frac, editor.guidance_scale)
        goals = []
        for i in range(0, len(validation), 8):
            goals += goal_editor.generate(list(validation.first[i : i + 8]), validation.instructions[i : i + 8],
                                          [params.goals.seed + j for j in range(i, min(i + 8, len(validation)))])
        records = [placement(validation.first[i], goals[i], validation.last[i], validation.instructions[i],
                             validation.tasks[i], palette) for i in range(len(validation))]
        results[f"{budget} steps, alpha {alpha}, inject_frac {inject_frac}"] = {
            **placement_summary(records, validation.last.shape[1]), "cpu_s": time.process_time() - start}
        results_path.write_text(json.dumps(results, indent=1))
        previous, previous_budget = base, budget
    print("| transformer steps, injection | task-mean error (px) | within tolerance (%) | found (%) | named error (px) | moved named (%) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for budget, r in results.items():
        moved = r["moved_named"]
        print(f"| {budget} | {cell(r['task_mean_error'])} | {100 * r['within_tolerance']['estimate']:.1f} | "
              f"{100 * r['found']:.0f} | {r['named_error']['estimate']:.1f} | "
              f"{100 * moved['estimate']:.0f} [{100 * moved['low']:.0f}, {100 * moved['high']:.0f}] |")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
