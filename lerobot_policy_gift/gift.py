"""The GIFT pathway every family of the plugin shares: config fields, the goal injection, the goal tag the hook
reads, the trainable groups and strict weight loading.

    E_t = Proj_o(F_t) + ZeroConv(Proj_g(F_g - F_t))     on the goal camera only; other cameras: Proj_o(F_t)

Proj_o is the backbone's own vision->language projector, Proj_g a deep copy of it, ZeroConv a zero-initialised
per-token linear, so a fresh GIFT policy acts exactly like its base. F_g is encoded once per episode
(`reset(goal=...)`); in training the goal is the episode's last frame (the config's delta indices).

The hook: the backbone's `embed_image` is wrapped per instance. The image preparation tags the goal camera's
prepared tensor with F_g; the wrapper adds the goal term only for a tagged tensor, so a re-run of embed_image
(gradient checkpointing in backward) sees the same tag, with no per-call state. The GIFT weights live under
`model.gift` (π0's loader prefixes keys that don't start with `model.`), LoRA, when on, inside the VLM's language
model or the action expert's transformer (`lora_home`). Proj_g and ZeroConv take the projector's device and dtype
(a bf16 VLM gives a bf16 goal path), and the goal image goes to the vision tower's device.
"""

from __future__ import annotations

import copy
import functools
from dataclasses import dataclass, field

import torch
from lerobot.processor import ObservationProcessorStep, ProcessorStepRegistry, RenameObservationsProcessorStep
from lerobot.utils.constants import OBS_IMAGE
from safetensors.torch import load_file
from torch import nn

# Frames ahead of t the training goal is read from. LeRobotDataset clamps a delta index to the episode's
# last frame, so with any offset longer than an episode the goal is that episode's last frame.
GOAL_OFFSET = 1_000_000
GOAL_TAG = "_gift_goal_features"   # attribute on a prepared image tensor: F_g for that camera
GIFT_PREFIX = "model.gift."
LORA_MARK = "lora_"
# where LoRA goes: the VLM's language model, or the action expert's transformer (the paper's π0.5 recipe: its own
# weights are then frozen, LoRA trains in their place)
LORA_HOMES = ("vlm", "action_expert")


@dataclass
class GiftFields:
    """The GIFT fields of a `gift_<type>` config, mixed in before the base config class."""
    # the camera GIFT injects the goal into (the third-person view); None: the first image feature
    goal_camera: str | None = None
    semantic_contrast: bool = True      # Proj_g sees F_g - F_t (False: F_g, the ablation)
    lora_rank: int = 0                  # > 0: peft LoRA of this rank in `lora_home`
    lora_alpha: float = 16.0
    lora_targets: list[str] = field(default_factory=lambda: ["q_proj", "v_proj"])
    lora_home: str = "vlm"              # one of LORA_HOMES

    def __post_init__(self):
        super().__post_init__()
        if self.lora_rank < 0:
            raise ValueError(f"lora_rank must be >= 0, got {self.lora_rank}")
        if self.lora_home not in LORA_HOMES:
            raise ValueError(f"lora_home must be one of {LORA_HOMES}, got {self.lora_home!r}")

    @property
    def observation_delta_indices(self) -> list:
        """Frame t and the episode's last frame (the training goal; policies read index 0 as the observation)."""
        return [0, GOAL_OFFSET]


class GoalInjection(nn.Module):
    """goal term = ZeroConv(Proj_g(F_g - F_t)): Proj_g a copy of the projector, ZeroConv a zero per-token linear."""

    def __init__(self, projector: nn.Module, semantic_contrast: bool = True) -> None:
        super().__init__()
        last = [m for m in projector.modules() if isinstance(m, nn.Linear)][-1]
        self.semantic_contrast = semantic_contrast
        self.proj_g = copy.deepcopy(projector).requires_grad_(True)
        # the projector's device and dtype (a bf16 VLM: bf16 Proj_g, so a bf16 ZeroConv)
        self.zero_conv = nn.Linear(last.out_features, last.out_features, device=last.weight.device,
                                   dtype=last.weight.dtype)
        nn.init.zeros_(self.zero_conv.weight)
        nn.init.zeros_(self.zero_conv.bias)

    def forward(self, f_t: torch.Tensor, f_g: torch.Tensor) -> torch.Tensor:
        goal = f_g - f_t if self.semantic_contrast else f_g.expand_as(f_t)
        return self.zero_conv(self.proj_g(goal))


def with_goal(embedding: torch.Tensor, f_t: torch.Tensor, image: torch.Tensor, injection: GoalInjection):
    """Proj_o(F_t), plus the goal term where `image` carries the goal tag."""
    f_g = getattr(image, GOAL_TAG, None)
    return embedding if f_g is None else embedding + injection(f_t, f_g.to(f_t.dtype))


def module_parameters(root: nn.Module, names) -> list[nn.Parameter]:
    return [p for name in names for p in root.get_submodule(name).parameters()]


class GiftPolicy:
    """GIFT on a lerobot policy class, mixed in before it (`class GiftXPolicy(GiftPolicy, XPolicy)`).

    A family names, as paths under `policy.model`: PROJECTOR (Proj_o), TEXT_MODEL (the VLM's language model),
    EMBED_OWNER (whose `embed_image` is wrapped), EXPERT_MODULES (the action expert's transformer first, then its
    projections); and gives
    `embed_image_with_goal(owner, injection, image)`, `vision_features(pixels)` (F_t) and `base_images(batch)`
    (the base class's image preparation)."""

    PROJECTOR: str
    TEXT_MODEL: str
    EMBED_OWNER: str
    EXPERT_MODULES: tuple[str, ...]

    def __init__(self, config, **kwargs) -> None:
        super().__init__(config, **kwargs)
        self.model.gift = GoalInjection(self.model.get_submodule(self.PROJECTOR), config.semantic_contrast)
        owner = self.model.get_submodule(self.EMBED_OWNER)
        owner.embed_image = functools.partial(self.embed_image_with_goal, owner, self.model.gift)
        if config.lora_rank:
            from peft import LoraConfig, inject_adapter_in_model

            home = self.EXPERT_MODULES[0] if config.lora_home == "action_expert" else self.TEXT_MODEL
            inject_adapter_in_model(LoraConfig(r=config.lora_rank, lora_alpha=config.lora_alpha,
                                               target_modules=list(config.lora_targets)),
                                    self.model.get_submodule(home))
        self.goal_camera = config.goal_camera or next(iter(config.image_features))
        if self.goal_camera not in config.image_features:
            raise ValueError(f"goal_camera {self.goal_camera!r} is not an image feature {list(config.image_features)}")
        self.requires_grad_(False)
        for group in self.gift_parameter_groups().values():
            for parameter in group:
                parameter.requires_grad_(True)

    # ---- what GIFT trains ---------------------------------------------------------------------------
    def gift_parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """Proj_g, ZeroConv, the action expert with its in/out projections, and LoRA when on. With LoRA on the
        action expert, the expert's transformer trains through LoRA only (its own weights stay frozen)."""
        lora = [p for name, p in self.named_parameters() if LORA_MARK in name]
        expert = self.EXPERT_MODULES[1:] if lora and self.config.lora_home == "action_expert" else self.EXPERT_MODULES
        groups = {"proj_g": list(self.model.gift.proj_g.parameters()),
                  "injection": list(self.model.gift.zero_conv.parameters()),
                  "action_expert": module_parameters(self.model, expert)}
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
        """F_g: the goal image (moved to the model's device) through the policy's own image preparation and the
        (frozen) vision tower. SmolVLA's image preparation keeps a tensor where it is, π's moves it."""
        goal = goal.to(self.model.gift.zero_conv.weight.device)
        return self.vision_features(self.base_images({self.goal_camera: goal})[0][0])

    def forward(self, batch, *args, **kwargs):
        """The training loss: the goal camera must hold (frame t, goal frame), as the config's delta indices give;
        a batch without that frame axis raises (it would otherwise train on a stale episode goal)."""
        goal = batch.get(self.goal_camera)
        if goal is None or goal.ndim != 5:
            raise ValueError(f"a GIFT training batch needs the goal camera {self.goal_camera!r} as (B, frames, C, H, "
                             f"W) with the goal as the last frame, got {None if goal is None else tuple(goal.shape)}: "
                             "read the dataset with the policy config's delta indices (observation_delta_indices)")
        return super().forward(batch, *args, **kwargs)

    def gift_preprocessor(self, preprocessor):
        """The base checkpoint's preprocessor as this GIFT policy needs it (a family may add a step)."""
        return preprocessor

    def images_with_goal(self, batch):
        """The base class's images of frame t, the goal camera's tagged with F_g (the batch's last frame in
        training, the episode's goal at inference)."""
        frames = {k: v[:, 0] if k in self.config.image_features and v.ndim == 5 else v for k, v in batch.items()}
        images, masks = self.base_images(frames)
        goal = batch[self.goal_camera]
        f_g = self.encode_goal(goal[:, -1]) if goal.ndim == 5 else getattr(self, "_episode_goal", None)
        if f_g is None:
            raise ValueError("a GIFT policy needs a goal: call reset(goal=image) before acting, or train on "
                             "batches whose goal camera holds (frame t, goal frame), as the config's delta indices give "
                             "(lerobot-eval passes no goal: evaluate with the project's evaluate stage, see the README)")
        present = [k for k in self.config.image_features if k in batch]
        setattr(images[present.index(self.goal_camera)], GOAL_TAG, f_g)
        return images, masks

    # ---- weights ------------------------------------------------------------------------------------
    @classmethod
    def checkpoint_state(cls, model, state: dict) -> dict:
        """A checkpoint's tensors under this class's state-dict names (a family may rename)."""
        return state

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        """lerobot's loading hook, made strict for every family (lerobot itself only warns)."""
        state = cls.checkpoint_state(model, load_file(model_file, device=str(map_location or "cpu")))
        load_checked(model, state, f"model.{cls.PROJECTOR}.")
        return model


def load_checked(model: nn.Module, state: dict, projector: str) -> None:
    """Load `state` into `model`: a missing, unexpected or mis-shaped weight raises, and every tensor is compared
    after loading. A base checkpoint (no GIFT weights at all) converts: Proj_g copies its projector (`projector`
    is that key prefix), ZeroConv and LoRA keep their initialisation."""
    own = model.state_dict()
    if not any(_is_gift_key(k) for k in state):
        state = {_lora_base_key(k, own): v for k, v in state.items()}
        for key in own:
            if key.startswith(GIFT_PREFIX + "proj_g."):
                state[key] = state[projector + key[len(GIFT_PREFIX + "proj_g."):]]
            elif _is_gift_key(key):
                state[key] = own[key]
    state = {**_tied_copies(model, state), **state}
    model.load_state_dict(state, strict=True)
    loaded = model.state_dict()
    differ = [k for k, v in state.items() if not torch.equal(loaded[k], v.to(loaded[k]))]
    if differ:
        raise RuntimeError(f"{len(differ)} weights differ from the checkpoint after loading, e.g. {differ[:3]}")


def _tied_copies(model: nn.Module, state: dict) -> dict:
    """A tied weight is written once (safetensors keeps one name): its other names, from the one in `state`."""
    names = {}
    for name, tensor in model.state_dict(keep_vars=True).items():
        names.setdefault(id(tensor), []).append(name)
    return {alias: state[kept] for group in names.values() if len(group) > 1
            for kept in group if kept in state for alias in group if alias not in state}


def _is_gift_key(key: str) -> bool:
    return key.startswith(GIFT_PREFIX) or LORA_MARK in key


def _lora_base_key(key: str, own: dict) -> str:
    """A base checkpoint's `...q_proj.weight` is `...q_proj.base_layer.weight` once LoRA wraps q_proj."""
    head, _, leaf = key.rpartition(".")
    wrapped = f"{head}.base_layer.{leaf}"
    return wrapped if wrapped in own and key not in own else key


# ---- processors -----------------------------------------------------------------------------------------

@ProcessorStepRegistry.register(name="gift_frame_t")
@dataclass
class FrameTStep(ObservationProcessorStep):
    """Frame t of every observation but the images. The GIFT config's delta indices give each observation
    (frame t, the episode's last frame); the policy reads the goal camera's last frame as the goal and frame t
    of every image itself. π0.5 writes the state into its prompt, so this runs before the tokenizer (as the
    first step after renaming); it names no camera, so a renamed or re-chosen goal camera needs no change here."""

    def observation(self, observation):
        return {k: v[:, 0] if isinstance(v, torch.Tensor) and v.ndim == 3 and not k.startswith(OBS_IMAGE) else v
                for k, v in observation.items()}

    def transform_features(self, features):
        return features


def with_frame_step(preprocessor):
    """`preprocessor` with FrameTStep right after its renaming step (once)."""
    steps = list(preprocessor.steps)
    if not any(isinstance(step, FrameTStep) for step in steps):
        at = next((i + 1 for i, step in enumerate(steps) if isinstance(step, RenameObservationsProcessorStep)), 0)
        steps.insert(at, FrameTStep())
    preprocessor.steps = steps
    return preprocessor
