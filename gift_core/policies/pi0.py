"""mini-pi0: a flow-matching action expert predicting action chunks (pi0).

The action expert is a small transformer over the chunk's action tokens that cross-attends to the
trunk's token prefix. It learns the velocity noise - action of the path x_s = s * noise + (1 - s) * action
and is integrated from s=1 to 0 with diffusers' FlowMatchEulerDiscreteScheduler.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from diffusers import FlowMatchEulerDiscreteScheduler
from torch import nn

from gift_core.policies.base import MiniVLA, PolicyConfig, initial_noise, timestep_embedding

TIMESCALE = 1000  # the scheduler's timesteps are sigma * 1000


@dataclass
class MiniPi0Config(PolicyConfig):
    type: ClassVar[str] = "mini-pi0"
    chunk_size: int = 8
    n_action_steps: int = 4
    expert_depth: int = 2
    num_inference_steps: int = 10


class ActionExpert(nn.Module):
    """v(x_s, s, prefix): noisy chunk (B, chunk, A) -> velocity (B, chunk, A)."""

    def __init__(self, action_dim: int, chunk_size: int, dim: int, heads: int, depth: int) -> None:
        super().__init__()
        self.dim = dim
        self.x_in = nn.Linear(action_dim, dim)
        self.t_in = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, dim))
        self.pos = nn.Parameter(torch.randn(1, chunk_size, dim) * 0.02)
        layer = nn.TransformerDecoderLayer(dim, heads, 4 * dim, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.decoder = nn.TransformerDecoder(layer, depth, norm=nn.LayerNorm(dim))
        self.out = nn.Linear(dim, action_dim)

    def forward(self, x: torch.Tensor, timestep: torch.Tensor, prefix: torch.Tensor) -> torch.Tensor:
        h = self.x_in(x) + self.pos + self.t_in(timestep_embedding(timestep, self.dim))[:, None]
        return self.out(self.decoder(h, prefix))


class MiniPi0(MiniVLA):
    config_class = MiniPi0Config

    def build_action_head(self) -> nn.Module:
        c = self.config
        self.scheduler = FlowMatchEulerDiscreteScheduler(num_train_timesteps=TIMESCALE, shift=1.0)
        return ActionExpert(c.action_dim, c.chunk_size, c.dim, c.heads, c.expert_depth)

    def action_loss(self, context, actions, generator=None):
        noise = torch.randn(actions.shape, generator=generator)
        sigma = torch.rand(len(actions), generator=generator)
        s = sigma[:, None, None]
        noisy = s * noise + (1 - s) * actions
        return F.mse_loss(self.action_head(noisy, sigma * TIMESCALE, context), noise - actions)

    def sample_actions(self, context, generator=None):
        x = initial_noise((len(context), self.config.chunk_size, self.config.action_dim), generator)
        self.scheduler.set_timesteps(self.config.num_inference_steps)
        for t in self.scheduler.timesteps:
            velocity = self.action_head(x, t.expand(len(x)), context)
            x = self.scheduler.step(velocity, t, x).prev_sample
        return x
