"""Test data for the policy tests: episodes built from constructed arrays, and random feature batches."""

from __future__ import annotations

import numpy as np
import torch

from gift_core.data.episodes import Episode
from gift_core.encoders import FEATURE_SHAPE, TEXT_DIM

# One intra-op thread: on this shared 2-core machine, two spinning threads per process run many times slower.
torch.set_num_threads(1)

STATE_DIM = 8
SMALL = {"state_dim": STATE_DIM, "dim": 32, "depth": 1, "heads": 2}   # fast test configs
INSTRUCTIONS = ["pick up the red cube", "open the drawer", "put the blue cube in the basket"]


def constructed_episodes(n: int = 4, length: int = 12, size: int = 128, seed: int = 0) -> list[Episode]:
    """Episodes whose frames brighten towards the goal and whose actions depend on the state."""
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(n):
        base = rng.integers(0, 200, (1, size, size, 3))
        ramp = np.linspace(0, 55, length)[:, None, None, None]
        images = (base + ramp).astype(np.uint8)
        states = rng.normal(size=(length, STATE_DIM)).astype(np.float32)
        actions = np.tanh(states[:, :7] + 0.1 * rng.normal(size=(length, 7))).astype(np.float32)
        episodes.append(Episode(images, states, actions, INSTRUCTIONS[i % len(INSTRUCTIONS)], "pick", True, seed=i))
    return episodes


def random_inputs(batch: int = 3, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {"f_t": 6 * torch.rand(batch, *FEATURE_SHAPE, generator=g),
            "f_g": 6 * torch.rand(batch, *FEATURE_SHAPE, generator=g),
            "text": torch.randn(batch, TEXT_DIM, generator=g),
            "state": torch.randn(batch, STATE_DIM, generator=g)}
