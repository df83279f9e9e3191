"""The editor's training data: (first frame, last frame, instruction) triples written by the split stage."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from gift_core.data.format import TRIPLES


@dataclass
class Triples:
    first: np.ndarray           # uint8 (N, H, W, 3): the initial observation
    last: np.ndarray            # uint8 (N, H, W, 3): the terminal frame (the goal)
    instructions: list[str]
    tasks: list[str]
    episode_indices: list[int]
    seeds: list[int]            # the episodes' simulator seeds (-1 where the split did not record one)

    def __len__(self) -> int:
        return len(self.instructions)


def load_triples(split_dir: str | Path, part: str) -> Triples:
    """Read triples_{part}.jsonl (image paths relative to split_dir) with its frames."""
    if part not in ("train", "eval"):
        raise ValueError(f"unknown split part {part!r}; valid: ['train', 'eval']")
    split_dir = Path(split_dir)
    path = split_dir / TRIPLES.format(part=part)
    if not path.exists():
        raise FileNotFoundError(f"triples missing: {path} (run the split stage)")
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    if not rows:
        raise ValueError(f"{path} holds no triples")
    load = lambda name: np.asarray(Image.open(split_dir / name).convert("RGB"))  # noqa: E731
    return Triples(
        first=np.stack([load(r["first"]) for r in rows]), last=np.stack([load(r["last"]) for r in rows]),
        instructions=[r["instruction"] for r in rows], tasks=[r["task"] for r in rows],
        episode_indices=[int(r["episode_index"]) for r in rows], seeds=[int(r.get("seed", -1)) for r in rows],
    )
