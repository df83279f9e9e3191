"""The adapter API every backbone family implements, and the shared mini-VLA body.

A policy is a config dataclass plus a module (LeRobot habit). The body is:

    F_t  = ImageEncoder(o_t)                      frozen MobileNetV2, FEATURE_SHAPE (96, 8, 8), shared by all families
    E_t  = Proj_o(F_t)   [+ GoalInjector(...)]     1x1-conv projection to 64 image tokens
    ctx  = Trunk([E_t tokens, text, state, queries])   small transformer: the "VLM" stand-in
    a    = ActionHead(ctx)                        family-specific: bins / diffusion / flow matching

Families subclass `MiniVLA` and fill in `build_action_head`, `action_loss` and `sample_actions`.
The frozen encoders are process-wide singletons (gift_core.encoders) and are not part of the saved weights.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from safetensors.torch import load_model, save_model
from torch import nn

from gift_core.atomic import write_file
from gift_core.encoders import FEATURE_SHAPE, TEXT_DIM, encode_images, encode_texts, image_encoder, text_encoder
from gift_core.injection import GoalInjector

CONFIG_NAME = "config.json"
TRUNK_LORA_TARGETS = ("self_attn", "linear1", "linear2")   # per nn.TransformerEncoderLayer
WEIGHTS_NAME = "model.safetensors"


@dataclass
class PolicyConfig:
    """Fields shared by every family. `goal=False` is a base (or baseline) policy; True adds the injector."""

    type: ClassVar[str] = ""
    state_dim: int = 8
    action_dim: int = 7
    dim: int = 64                 # trunk width; small so an epoch on cached features takes seconds on a CPU
    depth: int = 2
    heads: int = 4
    chunk_size: int = 4           # actions predicted per inference
    n_action_steps: int = 4       # of those, executed open-loop before the next inference
    goal: bool = False
    semantic_contrast: bool = True
    injection: str = "zeroconv"
    use_language: bool = True

    def __post_init__(self) -> None:
        if not 1 <= self.n_action_steps <= self.chunk_size:
            raise ValueError(f"n_action_steps={self.n_action_steps} must be in [1, chunk_size={self.chunk_size}]")
        if self.dim % self.heads:
            raise ValueError(f"dim={self.dim} must be divisible by heads={self.heads}")

    def to_dict(self) -> dict:
        return {"type": self.type, **dataclasses.asdict(self)}


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of (B,) timesteps in [0, 1000) or [0, 1] (scaled by the caller)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
    angles = t.float()[:, None] * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


def initial_noise(shape: tuple[int, ...], generator: torch.Generator | list[torch.Generator] | None) -> torch.Tensor:
    """Standard normal noise (B, ...): from one generator, or row i from generator[i] (one per episode of a
    batch, so each row draws what a lone episode with that generator would)."""
    if isinstance(generator, list):
        return torch.stack([torch.randn(shape[1:], generator=g) for g in generator])
    return torch.randn(shape, generator=generator)


class MiniVLA(nn.Module):
    config_class: ClassVar[type[PolicyConfig]] = PolicyConfig
    n_queries: ClassVar[int] = 0        # learned query tokens appended to the trunk input (set per family)

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.config = config
        d, n_image_tokens = config.dim, FEATURE_SHAPE[1] * FEATURE_SHAPE[2]
        self.proj_o = nn.Sequential(nn.Conv2d(FEATURE_SHAPE[0], d, 1), nn.GELU(), nn.Conv2d(d, d, 1))
        self.image_pos = nn.Parameter(torch.randn(1, n_image_tokens, d) * 0.02)
        self.text_proj = nn.Linear(TEXT_DIM, d)
        self.state_proj = nn.Linear(config.state_dim, d)
        self.queries = nn.Parameter(torch.randn(1, self.query_count(), d) * 0.02) if self.query_count() else None
        layer = nn.TransformerEncoderLayer(d, config.heads, 4 * d, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.trunk = nn.TransformerEncoder(layer, config.depth, norm=nn.LayerNorm(d), enable_nested_tensor=False)
        self.action_head = self.build_action_head()
        self.injector = (GoalInjector(self.proj_o, d, config.semantic_contrast, config.injection, config.heads)
                         if config.goal else None)
        # normalisation statistics (set from the training data by `set_normalization`)
        self.register_buffer("action_low", -torch.ones(config.action_dim))
        self.register_buffer("action_high", torch.ones(config.action_dim))
        self.register_buffer("state_mean", torch.zeros(config.state_dim))
        self.register_buffer("state_std", torch.ones(config.state_dim))
        self._episodes: list[dict] = []
        self._texts: dict[str, torch.Tensor] = {}

    # ---- family hooks -------------------------------------------------------------------------------
    def query_count(self) -> int:
        return self.n_queries

    def build_action_head(self) -> nn.Module:
        raise NotImplementedError

    def action_loss(self, context: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """Training loss of the head given trunk outputs (B, N, D) and normalised actions (B, chunk, A)."""
        raise NotImplementedError

    def sample_actions(self, context: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """Normalised action chunk (B, chunk, A) from trunk outputs."""
        raise NotImplementedError

    # ---- adapter API --------------------------------------------------------------------------------
    @property
    def image_encoder(self) -> nn.Module:
        return image_encoder()

    @property
    def text_encoder(self) -> nn.Module:
        return text_encoder()

    def gift_parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """What GIFT fine-tuning trains: Proj_g, the injection layer and the action head (nothing else)."""
        groups = {"action_head": list(self.action_head.parameters())}
        if self.injector is not None:
            groups["proj_g"] = list(self.injector.proj_g.parameters())
            groups["injection"] = [p for m in self.injector.injection_modules() for p in m.parameters()]
        return groups

    def freeze_for_finetune(self) -> list[nn.Parameter]:
        """Freeze everything but the GIFT parameter groups; return the trainable parameters."""
        self.requires_grad_(False)
        trainable = [p for group in self.gift_parameter_groups().values() for p in group]
        for parameter in trainable:
            parameter.requires_grad_(True)
        return trainable

    def add_trunk_lora(self, rank: int, alpha: float | None = None) -> list[nn.Parameter]:
        """peft LoRA of `rank` on every trunk layer's attention and MLP (a training-time parametrisation: call
        `merge_trunk_lora` before evaluating or saving). Returns the LoRA parameters, trainable."""
        from peft import LoraConfig, get_peft_model

        if rank < 1:
            raise ValueError(f"trunk LoRA rank must be >= 1, got {rank}")
        self.trunk = get_peft_model(self.trunk, LoraConfig(r=rank, lora_alpha=alpha or 2 * rank,
                                                           target_modules=list(TRUNK_LORA_TARGETS)))
        return [p for p in self.trunk.parameters() if p.requires_grad]

    def merge_trunk_lora(self) -> "MiniVLA":
        """Fold the trunk's LoRA into its weights (peft's merge_and_unload). Needed, not only tidy: in eval mode
        nn.TransformerEncoderLayer's fast path reads the base weights directly and would skip LoRA."""
        from peft import PeftModel

        if isinstance(self.trunk, PeftModel):
            self.trunk = self.trunk.merge_and_unload()
        return self

    def with_goal_injection(self, semantic_contrast: bool = True, injection: str = "zeroconv",
                            use_language: bool = True) -> "MiniVLA":
        """A GIFT copy of this base policy: Proj_g = deepcopy(Proj_o), zero-initialised injection."""
        if self.injector is not None:
            raise ValueError("policy already has a goal injector")
        gift = copy.deepcopy(self)
        gift.config = dataclasses.replace(self.config, goal=True, semantic_contrast=semantic_contrast,
                                          injection=injection, use_language=use_language)
        gift.injector = GoalInjector(gift.proj_o, self.config.dim, semantic_contrast, injection, self.config.heads)
        return gift

    def set_normalization(self, states: np.ndarray, actions: np.ndarray) -> None:
        """Actions map their 1st..99th percentiles to [-1, 1] (OpenVLA's bounds); states are standardised."""
        low, high = np.quantile(actions, 0.01, axis=0), np.quantile(actions, 0.99, axis=0)
        degenerate = high - low < 1e-6
        low, high = np.where(degenerate, low - 1.0, low), np.where(degenerate, high + 1.0, high)
        self.action_low.copy_(torch.as_tensor(low, dtype=torch.float32))
        self.action_high.copy_(torch.as_tensor(high, dtype=torch.float32))
        self.state_mean.copy_(torch.as_tensor(states.mean(0), dtype=torch.float32))
        self.state_std.copy_(torch.as_tensor(states.std(0) + 1e-6, dtype=torch.float32))

    def normalize_actions(self, actions: torch.Tensor) -> torch.Tensor:
        scaled = 2 * (actions - self.action_low) / (self.action_high - self.action_low) - 1
        return scaled.clamp(-1, 1)

    def unnormalize_actions(self, actions: torch.Tensor) -> torch.Tensor:
        return (actions.clamp(-1, 1) + 1) / 2 * (self.action_high - self.action_low) + self.action_low

    # ---- forward ------------------------------------------------------------------------------------
    def encode_context(self, f_t: torch.Tensor, text: torch.Tensor, state: torch.Tensor,
                       f_g: torch.Tensor | None = None) -> torch.Tensor:
        """Trunk outputs (B, N, D) from F_t (B, *FEATURE_SHAPE), text (B, 384), raw state (B, S), F_g or None."""
        f_t = f_t.float()
        embedding = self.proj_o(f_t)
        if self.injector is not None:
            if f_g is None:
                raise ValueError("this GIFT policy needs a goal (f_g), got None")
            embedding = self.injector(embedding, f_t, f_g.float())
        tokens = [embedding.flatten(2).transpose(1, 2) + self.image_pos]
        if self.config.use_language:
            tokens.append(self.text_proj(text.float())[:, None])
        tokens.append(self.state_proj((state - self.state_mean) / self.state_std)[:, None])
        if self.queries is not None:
            tokens.append(self.queries.expand(len(f_t), -1, -1))
        return self.trunk(torch.cat(tokens, dim=1))

    def compute_loss(self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
        """batch: f_t, text, state, actions (B, chunk, A) raw, and f_g for goal policies."""
        context = self.encode_context(batch["f_t"], batch["text"], batch["state"], batch.get("f_g"))
        return self.action_loss(context, self.normalize_actions(batch["actions"]), generator)

    @torch.no_grad()
    def predict_chunk(self, f_t: torch.Tensor, text: torch.Tensor, state: torch.Tensor,
                      f_g: torch.Tensor | None = None, generator: torch.Generator | None = None) -> torch.Tensor:
        """Raw action chunk (B, chunk, A)."""
        context = self.encode_context(f_t, text, state, f_g)
        return self.unnormalize_actions(self.sample_actions(context, generator))

    # ---- rollout ------------------------------------------------------------------------------------
    def reset_episode(self, instruction: str, goal_image: np.ndarray | None = None, seed: int = 0) -> None:
        """Cache the episode's text embedding and F_g (encoded once here, reused at every step)."""
        self.reset_episodes([instruction], [goal_image], [seed])

    def act(self, obs: dict) -> np.ndarray:
        """One env action. Runs the image encoder and trunk once per chunk, then executes it open-loop."""
        return self.act_batch([obs])[0]

    # ---- batched rollout: N episodes in lockstep, one encoder and trunk forward per step for all ----
    def reset_episodes(self, instructions: list[str], goal_images: list[np.ndarray | None],
                       seeds: list[int]) -> None:
        """Start one episode per slot: slot i has instructions[i], goal_images[i] and its own noise
        generator seeded with seeds[i], so its sampled actions are those of a lone episode of that seed."""
        if self.injector is not None and any(g is None for g in goal_images):
            raise ValueError("this GIFT policy needs a goal image at reset_episode, got None")
        if self.injector is None and any(g is not None for g in goal_images):
            raise ValueError("this policy has no goal injector; pass goal_image=None")
        f_g = encode_images(np.stack(goal_images)) if self.injector is not None else None
        self._episodes = [{"text": self._instruction_embedding(text), "f_g": None if f_g is None else f_g[i:i + 1],
                           "queue": deque(), "generator": torch.Generator().manual_seed(seed)}
                          for i, (text, seed) in enumerate(zip(instructions, seeds))]

    def _instruction_embedding(self, instruction: str) -> torch.Tensor:
        """(1, 384), each instruction encoded alone (unpadded) once per process."""
        if instruction not in self._texts:
            self._texts[instruction] = encode_texts([instruction])
        return self._texts[instruction]

    @torch.inference_mode()
    def act_batch(self, observations: list[dict | None]) -> list[np.ndarray | None]:
        """One action per slot (None for a slot whose observation is None: its episode has ended). The slots
        whose chunk is used up go through the image encoder, trunk and head together, as one batch."""
        if len(observations) != len(self._episodes):
            raise RuntimeError(f"{len(observations)} observations for {len(self._episodes)} episodes: "
                               "call reset_episode(s) first")
        refill = [i for i, obs in enumerate(observations) if obs is not None and not self._episodes[i]["queue"]]
        if refill:
            episodes = [self._episodes[i] for i in refill]
            f_t = encode_images(np.stack([observations[i]["image"] for i in refill]))
            state = torch.as_tensor(np.stack([observations[i]["state"] for i in refill]), dtype=torch.float32)
            f_g = torch.cat([e["f_g"] for e in episodes]) if self.injector is not None else None
            chunks = self.predict_chunk(f_t, torch.cat([e["text"] for e in episodes]), state, f_g,
                                        [e["generator"] for e in episodes])
            for episode, chunk in zip(episodes, chunks[:, :self.config.n_action_steps].numpy()):
                episode["queue"].extend(chunk)
        return [None if obs is None else episode["queue"].popleft().astype(np.float32)
                for obs, episode in zip(observations, self._episodes)]

    def needs_images(self) -> list[bool]:
        """Per slot: whether its next act_batch reads the observation's image (its chunk is used up)."""
        return [not episode["queue"] for episode in self._episodes]

    # ---- persistence --------------------------------------------------------------------------------
    def save_pretrained(self, directory: str | Path) -> Path:
        """model.safetensors and config.json (with the registered `type`), each written atomically."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        write_file(directory / WEIGHTS_NAME, lambda tmp: save_model(self, str(tmp)))
        write_file(directory / CONFIG_NAME, json.dumps(self.config.to_dict(), indent=2))
        return directory

    @classmethod
    def from_pretrained(cls, directory: str | Path) -> "MiniVLA":
        directory = Path(directory)
        fields = json.loads((directory / CONFIG_NAME).read_text())
        name = fields.pop("type")
        if name != cls.config_class.type:
            raise ValueError(f"{directory} holds a {name!r} policy, not {cls.config_class.type!r}")
        policy = cls(cls.config_class(**fields))
        load_model(policy, str(directory / WEIGHTS_NAME))
        return policy.eval()
