"""mini-openvla: discretised action tokens, 256 bins per dimension (OpenVLA's action tokenizer).

Each action dimension of each chunk step is one learned query token; the action head (OpenVLA's LM-head
tail) classifies it into one of 256 uniform bins over the normalised range [-1, 1]. Decoding is greedy.
The chunk is decoded in parallel (as OpenVLA-OFT), which keeps rollouts cheap on a CPU.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from gift_core.policies.base import MiniVLA, PolicyConfig


@dataclass
class MiniOpenVLAConfig(PolicyConfig):
    type: ClassVar[str] = "mini-openvla"
    n_bins: int = 256


class ActionTokenizer:
    """Uniform bins over [-1, 1]: action -> bin index, and index -> bin centre."""

    def __init__(self, n_bins: int = 256) -> None:
        self.n_bins = n_bins

    def encode(self, actions: torch.Tensor) -> torch.Tensor:
        return ((actions.clamp(-1, 1) + 1) / 2 * self.n_bins).floor().long().clamp(0, self.n_bins - 1)

    def decode(self, tokens: torch.Tensor) -> torch.Tensor:
        return (tokens.float() + 0.5) * (2.0 / self.n_bins) - 1.0


class MiniOpenVLA(MiniVLA):
    config_class = MiniOpenVLAConfig

    def query_count(self) -> int:
        return self.config.chunk_size * self.config.action_dim

    def build_action_head(self) -> nn.Module:
        self.tokenizer = ActionTokenizer(self.config.n_bins)
        d = self.config.dim
        return nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, self.config.n_bins))

    def action_logits(self, context: torch.Tensor) -> torch.Tensor:
        return self.action_head(context[:, -self.query_count():])

    def action_loss(self, context, actions, generator=None):
        logits = self.action_logits(context)
        targets = self.tokenizer.encode(actions).flatten(1)
        return F.cross_entropy(logits.flatten(0, 1), targets.flatten())

    def sample_actions(self, context, generator=None):
        tokens = self.action_logits(context).argmax(-1)
        return self.tokenizer.decode(tokens).view(len(context), self.config.chunk_size, self.config.action_dim)
