"""mini-cogact: a diffusion action head on the cognition feature, predicting an action chunk (CogACT).

The trunk's single cognition query token conditions a residual-MLP denoiser (CogACT uses a DiT), trained
with the DDPM forward process and sampled with diffusers' DDIMScheduler. The denoiser predicts the clean
chunk by default (`prediction_type="sample"`): with the few optimiser steps a CPU affords, epsilon
prediction learned the unconditional action distribution and ignored the cognition feature.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler
from torch import nn

from gift_core.policies.base import MiniVLA, PolicyConfig, initial_noise, timestep_embedding


@dataclass
class MiniCogACTConfig(PolicyConfig):
    type: ClassVar[str] = "mini-cogact"
    dim: int = 128                      # a wider, deeper trunk and a smaller head: the head is 16% of the
    depth: int = 3                      # from-scratch parameters instead of 80% (docs/testbed.md, E3)
    chunk_size: int = 8
    n_action_steps: int = 4
    head_dim: int = 128
    head_depth: int = 2
    num_train_timesteps: int = 100
    num_inference_steps: int = 10
    repeated_diffusion_steps: int = 4   # noise draws per sample and step (CogACT's trick: the trunk runs once)
    prediction_type: str = "sample"     # or "epsilon" / "v_prediction", as diffusers' schedulers name them

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.prediction_type not in ("sample", "epsilon", "v_prediction"):
            raise ValueError(f"unknown prediction_type {self.prediction_type!r}; valid: sample, epsilon, v_prediction")


class ResidualBlock(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.net(x)


class DiffusionHead(nn.Module):
    """Denoiser (x_t, t, cognition) -> the scheduler's prediction target (clean chunk, noise or velocity)."""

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
                                       clip_sample=True, prediction_type=c.prediction_type)
        return DiffusionHead(c.chunk_size * c.action_dim, c.dim, c.head_dim, c.head_depth)

    def action_loss(self, context, actions, generator=None):
        repeats = self.config.repeated_diffusion_steps
        cognition = context[:, -1].repeat_interleave(repeats, 0)
        actions = actions.repeat_interleave(repeats, 0)
        noise = torch.randn(actions.shape, generator=generator)
        t = torch.randint(0, self.config.num_train_timesteps, (len(actions),), generator=generator)
        noisy = self.scheduler.add_noise(actions, noise, t)
        if self.config.prediction_type == "epsilon":
            target = noise
        elif self.config.prediction_type == "sample":
            target = actions
        else:
            target = self.scheduler.get_velocity(actions, noise, t)
        return F.mse_loss(self.action_head(noisy, t, cognition), target)

    def sample_actions(self, context, generator=None):
        cognition = context[:, -1]
        x = initial_noise((len(context), self.config.chunk_size, self.config.action_dim), generator)
        self.scheduler.set_timesteps(self.config.num_inference_steps)
        for t in self.scheduler.timesteps:
            prediction = self.action_head(x, t.expand(len(x)), cognition)
            x = self.scheduler.step(prediction, t, x).prev_sample
        return x
