"""GoalInjector: the GIFT goal pathway (paper section 3.2).

    F_delta = F_g - F_t
    E_t     = ZeroConv(Proj_g(F_delta)) + Proj_o(F_t)

Proj_g starts as a deep copy of the backbone's Proj_o; ZeroConv is a 1x1 convolution whose weight and
bias start at 0, so at step 0 E_t == Proj_o(F_t) and the GIFT policy acts exactly like its base.

Ablation variants (paper section 4.3, appendix):
- `semantic_contrast=False` feeds F_g instead of F_delta;
- `injection="film"`: FiLM from the pooled goal embedding, E_t = Proj_o(F_t) * (1 + gamma) + beta
  (its linear layer is zero-initialised too, so it also starts as the identity);
- `injection="cross_attn"`: observation tokens attend to goal tokens, E_t = Proj_o(F_t) + Attn(...),
  with standard (not zero) initialisation: the paper's variant that disrupts the pretrained policy.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

INJECTIONS = ("zeroconv", "film", "cross_attn")


def zero_module(module: nn.Module) -> nn.Module:
    for parameter in module.parameters():
        nn.init.zeros_(parameter)
    return module


class GoalInjector(nn.Module):
    def __init__(self, proj_o: nn.Module, dim: int, semantic_contrast: bool = True,
                 injection: str = "zeroconv", num_heads: int = 4) -> None:
        super().__init__()
        if injection not in INJECTIONS:
            raise ValueError(f"unknown injection {injection!r}; valid: {list(INJECTIONS)}")
        self.semantic_contrast = semantic_contrast
        self.injection = injection
        self.proj_g = copy.deepcopy(proj_o).requires_grad_(True)
        if injection == "zeroconv":
            self.zero_conv = zero_module(nn.Conv2d(dim, dim, kernel_size=1))
        elif injection == "film":
            self.film = zero_module(nn.Linear(dim, 2 * dim))
        else:
            self.norm = nn.LayerNorm(dim)
            self.cross_attn = nn.MultiheadAttention(dim, num_heads, batch_first=True)

    def injection_modules(self) -> list[nn.Module]:
        """The injection layer(s) proper (trained beside Proj_g)."""
        return [m for name, m in self.named_children() if name != "proj_g"]

    def forward(self, obs_embedding: torch.Tensor, f_t: torch.Tensor, f_g: torch.Tensor) -> torch.Tensor:
        """obs_embedding = Proj_o(F_t) (B, D, h, w); F_t (B, C, h, w); F_g (B or 1, C, h, w) -> E_t (B, D, h, w)."""
        goal = self.proj_g(f_g - f_t if self.semantic_contrast else f_g.expand_as(f_t))
        if self.injection == "zeroconv":
            return self.zero_conv(goal) + obs_embedding
        if self.injection == "film":
            gamma, beta = self.film(goal.mean(dim=(2, 3))).chunk(2, dim=-1)
            return obs_embedding * (1 + gamma[..., None, None]) + beta[..., None, None]
        queries = obs_embedding.flatten(2).transpose(1, 2)
        keys = self.norm(goal.flatten(2).transpose(1, 2))
        attended, _ = self.cross_attn(self.norm(queries), keys, keys, need_weights=False)
        return obs_embedding + attended.transpose(1, 2).reshape_as(obs_embedding)
