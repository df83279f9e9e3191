"""Goal-editor latency: ours (editor.steps) vs turbo (editor.turbo_steps) per goal, and the goal cache's hit speedup.

Uses models/editor/{base,lora} when the pipeline has trained them, else a freshly built tiny editor (latency does
not depend on the weights). Run: python bench/editor.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import torch

from gift_core.config import load_params
from gift_core.editor.data import Triples
from gift_core.editor.embedded import build_embedded_pipeline
from gift_core.editor.lora import train_editor_lora
from gift_core.editor.sources import SourceContext, build_source
from gift_core.goals import episode_requests, generate_goals
from gift_core.paths import editor_base_dir, editor_lora_dir
from gift_core.sim.base import EpisodeSpec

N_GOALS = 8


def editor_folders(params, work: Path) -> tuple[Path, Path, str]:
    if (editor_base_dir() / "model_index.json").exists() and editor_lora_dir().exists():
        return editor_base_dir(), editor_lora_dir(), "trained models/editor"
    build_embedded_pipeline().save_pretrained(work / "base")
    frames = torch.randint(0, 255, (2, 128, 128, 3), dtype=torch.uint8).numpy()
    triples = Triples(frames, frames[::-1], ["pick up the red cube"] * 2, ["pick"] * 2, [0, 1], [0, 1])
    train_editor_lora(triples, work / "base", work / "lora", params)
    return work / "base", work / "lora", "untrained tiny editor"


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    torch.set_num_threads(1)  # faster than 2 on the shared 2-core machine
    params = load_params()
    editor = params.editor
    with tempfile.TemporaryDirectory() as work:
        base, lora, label = editor_folders(editor, Path(work))
        specs = [EpisodeSpec("tabletop", "pick", "visual_matching", seed) for seed in range(N_GOALS)]
        episodes = episode_requests(specs, params.dataset.image_size, progress=False)
        context = SourceContext(editor=editor, base=base, lora_dir=lora)
        print(f"editor: {label}; {editor.resolution} px panels; {N_GOALS} tabletop observations; 1 torch thread")
        latency = {}
        for name in ("ours", "turbo"):
            source = build_source(name, context)
            source.editor.generate([episodes[0][1]], [episodes[0][2]], [0])  # warm-up
            batch = timed(lambda: source.editor.generate([e[1] for e in episodes], [e[2] for e in episodes],
                                                         list(range(N_GOALS))))
            single = timed(lambda: source.editor.generate([episodes[0][1]], [episodes[0][2]], [1]))
            latency[name] = batch / N_GOALS
            steps = source.editor.schedule.steps
            print(f"{name:5s} ({steps:2d} steps + inversion): {1000 * batch / N_GOALS:7.1f} ms/goal in a batch of "
                  f"{N_GOALS}, {1000 * single:7.1f} ms for one goal alone")
        print(f"turbo / ours per-goal latency: {latency['turbo'] / latency['ours']:.2f} (target <= 0.33)")
        ours = build_source("ours", context)
        miss = timed(lambda: generate_goals(episodes, ours, 42, Path(work) / "cache", progress=False))
        hit = timed(lambda: generate_goals(episodes, ours, 42, Path(work) / "cache", progress=False))
        print(f"goal cache: {1000 * miss / N_GOALS:.1f} ms/goal on a miss, {1000 * hit / N_GOALS:.2f} ms/goal on a "
              f"hit: {miss / hit:.0f}x faster")


if __name__ == "__main__":
    main()
