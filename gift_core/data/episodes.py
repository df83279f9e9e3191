"""In-memory episodes: what the simulators produce and what training and the editor consume."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Episode:
    """One demonstration. Frame t pairs observation t with the action taken from it.

    The last frame is the terminal observation (the task done) with a hold action, so
    `images[-1]` is the episode's ground-truth goal image.
    """

    images: np.ndarray            # uint8 (T, H, W, 3)
    states: np.ndarray            # float32 (T, state_dim)
    actions: np.ndarray           # float32 (T, 7)
    instruction: str
    task: str
    success: bool
    seed: int = -1
    wrist_images: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def first_image(self) -> np.ndarray:
        return self.images[0]

    @property
    def goal_image(self) -> np.ndarray:
        return self.images[-1]
