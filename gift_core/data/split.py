"""Deterministic train/eval split by episode, stratified by task family, plus the editor's triples."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from gift_core.atomic import replace_dir
from gift_core.data.episodes import Episode
from gift_core.data.format import FRAMES_DIR, MANIFEST, TRIPLES


def split_episodes(tasks: list[str], train_fraction: float, seed: int, held_out_per_task: int = 0) -> dict[str, list[int]]:
    """Split episode indices per task family; every family keeps at least one episode on each side.
    held_out_per_task > 0 holds out exactly that many of each family (the goal-information set) instead of
    the 1 - train_fraction share."""
    rng = np.random.default_rng(seed)
    train, evaluation = [], []
    for family in sorted(set(tasks)):
        indices = np.array([i for i, t in enumerate(tasks) if t == family])
        if len(indices) < 2:
            raise ValueError(f"task family {family!r} has {len(indices)} episode(s); a split needs at least 2")
        rng.shuffle(indices)
        if held_out_per_task >= len(indices):
            raise ValueError(f"task family {family!r} has {len(indices)} episodes; holding out "
                             f"{held_out_per_task} leaves none to train on")
        n_eval = held_out_per_task or min(len(indices) - 1, max(1, round(len(indices) * (1.0 - train_fraction))))
        evaluation += indices[:n_eval].tolist()
        train += indices[n_eval:].tolist()
    return {"train": sorted(train), "eval": sorted(evaluation)}


def write_split(episodes: list[Episode], indices: list[int], out_dir: Path, *, dataset: str,
                train_fraction: float, seed: int, held_out_per_task: int = 0) -> dict:
    """Write manifest.json, triples_{train,eval}.jsonl and the first/last frames, atomically as a folder."""
    parts = split_episodes([e.task for e in episodes], train_fraction, seed, held_out_per_task)
    by_position = {"train": set(parts["train"]), "eval": set(parts["eval"])}
    manifest = {"dataset": dataset, "seed": seed, "train_fraction": train_fraction,
                "held_out_per_task": held_out_per_task}
    with replace_dir(Path(out_dir)) as partial:
        (partial / FRAMES_DIR).mkdir()
        for part, positions in by_position.items():
            rows = []
            for position in sorted(positions):
                episode, index = episodes[position], indices[position]
                names = {}
                for which, image in (("first", episode.first_image), ("last", episode.goal_image)):
                    names[which] = f"{FRAMES_DIR}/{index:06d}_{which}.png"
                    Image.fromarray(image).save(partial / names[which])
                rows.append({"episode_index": index, "task": episode.task, "instruction": episode.instruction,
                             "seed": episode.seed, **names})
            (partial / TRIPLES.format(part=part)).write_text("".join(json.dumps(r) + "\n" for r in rows))
            manifest[part] = [r["episode_index"] for r in rows]
        (partial / MANIFEST).write_text(json.dumps(manifest, indent=1))
    return manifest


def read_manifest(split_dir: Path) -> dict:
    path = Path(split_dir) / MANIFEST
    if not path.exists():
        raise FileNotFoundError(f"split manifest missing: {path} (run the split stage)")
    return json.loads(path.read_text())
