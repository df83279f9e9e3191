"""Shared inputs of the editor tests: small synthetic scenes (a coloured block that moves) and tiny params."""

from __future__ import annotations

import time

import numpy as np

from gift_core.config import EditorParams
from gift_core.editor.data import Triples
from gift_core.goals import GoalCache

COLOURS = {"red": (220, 30, 30), "green": (30, 200, 60), "blue": (40, 60, 220)}


def scene(row: int, col: int, colour: str, size: int = 128) -> np.ndarray:
    image = np.full((size, size, 3), 190, np.uint8)
    image[size // 2 :] = (120, 90, 60)  # table
    block = size // 6
    image[row : row + block, col : col + block] = COLOURS[colour]
    return image


def synthetic_triples(n: int, seed: int = 0) -> Triples:
    """The block moves right; the instruction names its colour."""
    rng = np.random.default_rng(seed)
    names = list(COLOURS)
    firsts, lasts, instructions = [], [], []
    for i in range(n):
        colour, row = names[i % len(names)], int(rng.integers(10, 90))
        firsts.append(scene(row, int(rng.integers(5, 40)), colour))
        lasts.append(scene(row, int(rng.integers(70, 100)), colour))
        instructions.append(f"push the {colour} block to the right")
    return Triples(np.stack(firsts), np.stack(lasts), instructions, ["push"] * n, list(range(n)), list(range(n)))


def tiny_params(**editor) -> EditorParams:
    values = dict(
        resolution=32, steps=4, turbo_steps=2, alpha=0.5, inject_frac=0.25, guidance_scale=30.0,
        pretrain=dict(vae_steps=4, transformer_steps=4, batch_size=4, lr=1e-3),
        lora=dict(rank=32, alpha=32, init="gaussian", epochs=1, batch_size=4, effective_batch=8, lr=1e-3,
                  text_dropout=0.1, image_dropout=0.1),
        susie=dict(train_steps=4, batch_size=4, lr=1e-3, text_dropout=0.05, image_dropout=0.05,
                   guidance_scale=7.5, image_guidance_scale=1.5),
    )
    values.update(editor)
    return EditorParams(**values)


def write_many(args: tuple) -> int:
    """One concurrent cache writer (a top-level function, so spawned processes can run it)."""
    root, keys, value, start_at = args
    cache = GoalCache(root)
    image = np.full((64, 64, 3), value, np.uint8)
    time.sleep(max(0.0, start_at - time.time()))  # all writers start together
    return sum(cache.put(key, image, {"writer": value}) for key in keys)
