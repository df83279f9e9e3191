"""The policy contract the stages rely on, apart from any model body.

Two families implement it: the embedded mini VLAs (`MiniVLA`, registered here as a virtual subclass) and
lerobot-backed VLAs (`gift_core.policies.lerobot_family.LeRobotVLA`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path

import numpy as np
import torch
from torch import nn

from gift_core.policies.base import MiniVLA


class PolicyContract(ABC):
    @abstractmethod
    def reset_episode(self, instruction: str, goal_image: np.ndarray | None = None, seed: int = 0) -> None:
        """Start an episode: cache what is fixed for it (the instruction, F_g of the goal image)."""

    @abstractmethod
    def act(self, obs: dict) -> np.ndarray:
        """One env action (7,) from the benchmark's observation dict."""

    @abstractmethod
    def compute_loss(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        """The training loss of one batch (the family's own batch layout), seeded by `generator`."""

    @abstractmethod
    def gift_parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """What GIFT fine-tuning trains, by group (Proj_g, the injection layer, the action head, ...)."""

    @abstractmethod
    def save_pretrained(self, directory: str | Path) -> Path:
        """Write the policy so that `from_pretrained(directory)` restores it exactly."""

    @classmethod
    @abstractmethod
    def from_pretrained(cls, directory: str | Path) -> "PolicyContract":
        """Load a policy written by `save_pretrained`."""


PolicyContract.register(MiniVLA)
