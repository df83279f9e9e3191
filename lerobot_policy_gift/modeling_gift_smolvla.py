"""GiftSmolVLAPolicy: lerobot's SmolVLAPolicy with the GIFT goal pathway hooked into its projector.

    F_t = vision_model(o_t)                    SmolVLM's vision tower (frozen), per camera
    E_t = Proj_o(F_t) + ZeroConv(Proj_g(F_g - F_t))     on the goal camera only; other cameras: Proj_o(F_t)

Proj_o is SmolVLM's `connector` (pixel shuffle + modality projection), Proj_g a deep copy of it, ZeroConv a
zero-initialised per-token linear, so a fresh GIFT policy acts exactly like its base. F_g is encoded once per
episode (`reset(goal=...)`); in training the goal is the episode's last frame (the config's delta indices).

The hook: `embed_image` of lerobot's SmolVLMWithExpertModel is wrapped per instance. `prepare_images` tags
the goal camera's prepared tensor with F_g; the wrapper adds the goal term only for a tagged tensor, so a
re-run of embed_image (gradient checkpointing in backward) sees the same tag, with no per-call state.
The GIFT weights live under `model.gift` (and LoRA, when on, inside the VLM), beside lerobot's own.
"""

from __future__ import annotations

import copy
import functools

import torch
from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
from lerobot.utils.constants import OBS_STATE
from safetensors.torch import load_file
from torch import nn

from lerobot_policy_gift.configuration_gift_smolvla import GiftSmolVLAConfig

GOAL_TAG = "_gift_goal_features"   # attribute on a prepared image tensor: F_g for that camera
GIFT_PREFIX = "model.gift."
LORA_MARK = "lora_"
EXPERT_MODULES = ("vlm_with_expert.lm_expert", "action_in_proj", "action_out_proj",
                  "action_time_mlp_in", "action_time_mlp_out")


class GoalInjection(nn.Module):
    """goal term = ZeroConv(Proj_g(F_g - F_t)): Proj_g a copy of the connector, ZeroConv a zero per-token linear."""

    def __init__(self, connector: nn.Module, dim: int, semantic_contrast: bool = True) -> None:
        super().__init__()
        self.semantic_contrast = semantic_contrast
        self.proj_g = copy.deepcopy(connector).requires_grad_(True)
        self.zero_conv = nn.Linear(dim, dim)
        nn.init.zeros_(self.zero_conv.weight)
        nn.init.zeros_(self.zero_conv.bias)

    def forward(self, f_t: torch.Tensor, f_g: torch.Tensor) -> torch.Tensor:
        goal = f_g - f_t if self.semantic_contrast else f_g.expand_as(f_t)
        return self.zero_conv(self.proj_g(goal))


def embed_image_with_goal(vlm_with_expert, injection: GoalInjection, image: torch.Tensor) -> torch.Tensor:
    """SmolVLMWithExpertModel.embed_image (vision tower, then connector) plus the goal term for tagged images."""
    vlm = vlm_with_expert.get_vlm_model()
    f_t = vlm.vision_model(pixel_values=image.to(dtype=vlm.vision_model.dtype)).last_hidden_state
    embedding = vlm.connector(f_t)
    f_g = getattr(image, GOAL_TAG, None)
    return embedding if f_g is None else embedding + injection(f_t, f_g.to(f_t.dtype))


class GiftSmolVLAPolicy(SmolVLAPolicy):
    config_class = GiftSmolVLAConfig
    name = "gift_smolvla"

    def __init__(self, config: GiftSmolVLAConfig, **kwargs) -> None:
        super().__init__(config, **kwargs)
        vlm_with_expert = self.model.vlm_with_expert
        self.model.gift = GoalInjection(vlm_with_expert.get_vlm_model().connector,
                                        vlm_with_expert.config.text_config.hidden_size, config.semantic_contrast)
        vlm_with_expert.embed_image = functools.partial(embed_image_with_goal, vlm_with_expert, self.model.gift)
        if config.lora_rank:
            from peft import LoraConfig, inject_adapter_in_model

            inject_adapter_in_model(LoraConfig(r=config.lora_rank, lora_alpha=config.lora_alpha,
                                               target_modules=list(config.lora_targets)),
                                    vlm_with_expert.get_vlm_model().text_model)
        self.goal_camera = config.goal_camera or next(iter(config.image_features))
        if self.goal_camera not in config.image_features:
            raise ValueError(f"goal_camera {self.goal_camera!r} is not an image feature {list(config.image_features)}")
        self.requires_grad_(False)
        for group in self.gift_parameter_groups().values():
            for parameter in group:
                parameter.requires_grad_(True)

    # ---- what GIFT trains ---------------------------------------------------------------------------
    def gift_parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """Proj_g, ZeroConv, the action expert with its in/out projections, and LoRA when on."""
        groups = {"proj_g": list(self.model.gift.proj_g.parameters()),
                  "injection": list(self.model.gift.zero_conv.parameters()),
                  "action_expert": [p for name in EXPERT_MODULES for p in self.model.get_submodule(name).parameters()]}
        lora = [p for name, p in self.named_parameters() if LORA_MARK in name]
        if lora:
            groups["lora"] = lora
        return groups

    def get_optim_params(self):
        return [p for p in self.parameters() if p.requires_grad]

    # ---- goals --------------------------------------------------------------------------------------
    def reset(self, goal: torch.Tensor | None = None) -> None:
        """New episode; `goal` (1, 3, H, W) float in [0, 1] is the goal camera's goal image, encoded here once."""
        super().reset()
        self._episode_goal = self.encode_goal(goal) if goal is not None else None

    @torch.no_grad()
    def encode_goal(self, goal: torch.Tensor) -> torch.Tensor:
        """F_g: the goal image through SmolVLA's own image preparation and the (frozen) vision tower."""
        pixels = super().prepare_images({self.goal_camera: goal})[0][0]
        vision = self.model.vlm_with_expert.get_vlm_model().vision_model
        return vision(pixel_values=pixels.to(dtype=vision.dtype)).last_hidden_state

    def prepare_images(self, batch):
        """SmolVLA's images of frame t, the goal camera's tagged with F_g (the batch's last frame in training,
        the episode's goal at inference)."""
        frames = {k: v[:, 0] if k in self.config.image_features and v.ndim == 5 else v for k, v in batch.items()}
        images, masks = super().prepare_images(frames)
        goal = batch[self.goal_camera]
        f_g = self.encode_goal(goal[:, -1]) if goal.ndim == 5 else getattr(self, "_episode_goal", None)
        if f_g is None:
            raise ValueError("a GIFT policy needs a goal: call reset(goal=image) before acting, or train on "
                             "batches whose goal camera holds (frame t, goal frame), as the config's delta indices give "
                             "(lerobot-eval passes no goal: evaluate with the project's evaluate stage, see the README)")
        present = [k for k in self.config.image_features if k in batch]
        setattr(images[present.index(self.goal_camera)], GOAL_TAG, f_g)
        return images, masks

    def prepare_state(self, batch):
        state = batch[OBS_STATE]
        return super().prepare_state({OBS_STATE: state[:, 0] if state.ndim > 2 else state})

    def forward(self, batch, noise=None, time=None, reduction: str = "mean"):
        # SmolVLA 0.4.4 reads the misspelt "actions_id_pad", so padded actions were never masked: pass it
        if "action_is_pad" in batch:
            batch = {**batch, "actions_id_pad": batch["action_is_pad"]}
        return super().forward(batch, noise=noise, time=time, reduction=reduction)

    # ---- weights ------------------------------------------------------------------------------------
    @classmethod
    def _load_as_safetensor(cls, model: "GiftSmolVLAPolicy", model_file: str, map_location: str, strict: bool):
        """Load strictly: a missing, unexpected or mis-shaped weight raises. A base SmolVLA checkpoint (no GIFT
        weights at all) converts: Proj_g copies its connector, ZeroConv and LoRA keep their initialisation."""
        state = load_file(model_file, device=str(map_location or "cpu"))
        own = model.state_dict()
        if not any(_is_gift_key(k) for k in state):
            state = {_lora_base_key(k, own): v for k, v in state.items()}
            connector = "model.vlm_with_expert.vlm.model.connector."
            for key in own:
                if key.startswith(GIFT_PREFIX + "proj_g."):
                    state[key] = state[connector + key[len(GIFT_PREFIX + "proj_g."):]]
                elif _is_gift_key(key):
                    state[key] = own[key]
        model.load_state_dict(state, strict=True)
        return model


def _is_gift_key(key: str) -> bool:
    return key.startswith(GIFT_PREFIX) or LORA_MARK in key


def _lora_base_key(key: str, own: dict) -> str:
    """A base checkpoint's `...q_proj.weight` is `...q_proj.base_layer.weight` once LoRA wraps q_proj."""
    head, _, leaf = key.rpartition(".")
    wrapped = f"{head}.base_layer.{leaf}"
    return wrapped if wrapped in own and key not in own else key
