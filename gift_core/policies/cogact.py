"""mini-cogact: a diffusion action head on the cognition feature, predicting an action chunk (CogACT).

The trunk's single cognition query token conditions a residual-MLP denoiser (CogACT uses a DiT); it is
trained to predict the noise (DDPM objective) and sampled with diffusers' DDIMScheduler.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler
from torch import nn

from gift_core.policies.base import MiniVLA, PolicyConfig, timestep_embedding


@dataclass
class MiniCogACTConfig(PolicyConfig):
    type: ClassVar[str] = "mini-cogact"
    chunk_size: int = 8
    n_action_steps: int = 4
    head_dim: int = 256
    head_depth: int = 3
    num_train_timesteps: int = 100
    num_inference_steps: int = 10


class ResidualBlock(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.net(x)


class DiffusionHead(nn.Module):
    """eps(x_t, t, cognition): flattened noisy chunk -> predicted noise."""

    def __init__(self, action_numel: int, cond_dim: int, dim: int, depth: int) -> None:
        super().__init__()
        self.dim = dim
        self.x_in = nn.Linear(action_numel, dim)
        self.t_in = nn.Sequential(nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, dim))
        self.c_in = nn.Linear(cond_dim, dim)
        self.blocks = nn.Sequential(*[ResidualBlock(dim) for _ in range(depth)])
        self.out = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, action_numel))

    def forward(self, x: torch.Tensor, t: torch.Tensor, cognition: torch.Tensor) -> torch.Tensor:
        h = self.x_in(x.flatten(1)) + self.t_in(timestep_embedding(t, self.dim)) + self.c_in(cognition)
        return self.out(self.blocks(h)).view_as(x)


class MiniCogACT(MiniVLA):
    config_class = MiniCogACTConfig
    n_queries = 1

    def build_action_head(self) -> nn.Module:
        c = self.config
        self.scheduler = DDIMScheduler(num_train_timesteps=c.num_train_timesteps, beta_schedule="squaredcos_cap_v2",
                                       clip_sample=True, prediction_type="epsilon")
        return DiffusionHead(c.chunk_size * c.action_dim, c.dim, c.head_dim, c.head_depth)

    def action_loss(self, context, actions, generator=None):
        cognition = context[:, -1]
        noise = torch.randn(actions.shape, generator=generator)
        t = torch.randint(0, self.config.num_train_timesteps, (len(actions),), generator=generator)
        noisy = self.scheduler.add_noise(actions, noise, t)
        return F.mse_loss(self.action_head(noisy, t, cognition), noise)

    def sample_actions(self, context, generator=None):
        cognition = context[:, -1]
        x = torch.randn(len(context), self.config.chunk_size, self.config.action_dim, generator=generator)
        self.scheduler.set_timesteps(self.config.num_inference_steps)
        for t in self.scheduler.timesteps:
            eps = self.action_head(x, t.expand(len(x)), cognition)
            x = self.scheduler.step(eps, t, x).prev_sample
        return x
