"""LeRobot-backed VLAs behind the policy contract: lerobot's own policy class, its processors, its dataset.

A backbone here is a lerobot policy type: the base is that class (e.g. `SmolVLAPolicy`, `PI05Policy`), its GIFT
variant the plugin's `gift_<type>` class (lerobot_policy_gift). Weights start from `init`: "scratch" (a tiny
build written by code, random weights: the embedded stand-in), a hub id or a local checkpoint folder.
π0 / π0.5 need lerobot >= 0.6; their tiny build (lerobot_policy_gift.tiny_pi) is pinned to lerobot 0.6.1.
Every load is checked: a missing or mis-shaped weight raises (lerobot itself only warns).
"""

from __future__ import annotations

import dataclasses
import json
from collections import deque
from pathlib import Path

import numpy as np
import torch
from torch import nn

from gift_core.atomic import replace_dir
from gift_core.data.format import IMAGE_KEY, STATE_KEY, WRIST_KEY
from gift_core.policies import LEROBOT_BACKBONES
from gift_core.policies.contract import PolicyContract

# the tiny from-scratch build: action chunking as the mini families (fields a config lacks are left out)
SCRATCH_FIELDS = {"chunk_size": 8, "n_action_steps": 4, "num_steps": 10}
PI_TYPES = ("pi0", "pi05")
# a from-scratch base learns whole (its VLM is random), as the mini bases do
SCRATCH_TRAIN_FIELDS = {"freeze_vision_encoder": False, "train_expert_only": False}


def default_device() -> str:
    return "cuda" if torch.cuda.is_available() else "cpu"


def _register_plugin() -> None:
    import lerobot_policy_gift  # noqa: F401  registers gift_smolvla (gift_pi0, gift_pi05) with lerobot


def gift_class(policy_type: str):
    """The plugin's GIFT policy class of a base type (smolvla -> GiftSmolVLAPolicy)."""
    from lerobot.policies.factory import get_policy_class

    _register_plugin()
    return get_policy_class(f"gift_{policy_type.removeprefix('gift_')}")


def _loading(directory, policy_type: str):
    """A tiny π build's folder loads at its size (lerobot_policy_gift.tiny_pi); anything else as it is."""
    from lerobot_policy_gift import tiny_pi

    return tiny_pi.loading(directory, policy_type)


def checkpoint_file(checkpoint: str | Path) -> str:
    if Path(checkpoint).is_dir():
        return str(Path(checkpoint) / "model.safetensors")
    from huggingface_hub import hf_hub_download

    return hf_hub_download(str(checkpoint), "model.safetensors")


def check_loaded(policy, checkpoint: str | Path) -> None:
    """Load `checkpoint`'s weights into a base policy again, strictly: lerobot loads SmolVLA non-strictly and
    π0 / π0.5 swallow load errors with a printed warning, so a mis-shaped checkpoint would train from random
    weights. (GIFT classes load strictly themselves.)"""
    from lerobot_policy_gift.gift import load_checked
    from safetensors.torch import load_file

    cls = gift_class(policy.config.type)
    weights = load_file(checkpoint_file(checkpoint), device=str(policy.config.device or "cpu"))
    state = cls.checkpoint_state(policy, weights)
    load_checked(policy, state, f"model.{cls.PROJECTOR}.")


def _forward(module, batch: dict, noise: torch.Tensor, time: torch.Tensor):
    """The policy's training forward with the given noise and time: SmolVLA, π0 and π0.5 all draw them through
    their inner model's `sample_noise` / `sample_time` when not given, shadowed here for the call."""
    model = module.model
    model.sample_noise, model.sample_time = (lambda shape, device: noise), (lambda size, device: time)
    try:
        return module.forward(batch)
    finally:
        del model.sample_noise, model.sample_time


def image_tensor(image: np.ndarray) -> torch.Tensor:
    """uint8 (H, W, 3) -> float (3, H, W) in [0, 1], as LeRobotDataset returns frames."""
    return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float() / 255.0


class LeRobotVLA(PolicyContract):
    """A lerobot policy with its pre/post processors. `module` is the lerobot policy (an nn.Module)."""

    def __init__(self, policy, preprocessor, postprocessor) -> None:
        self.module, self.preprocessor, self.postprocessor = policy, preprocessor, postprocessor
        self._episode: dict = {}

    @property
    def config(self):
        return self.module.config

    @property
    def is_gift(self) -> bool:
        return hasattr(self.module.model, "gift")

    def parameters(self):
        return self.module.parameters()

    def train(self, mode: bool = True) -> "LeRobotVLA":
        self.module.train(mode)
        return self

    def eval(self) -> "LeRobotVLA":
        return self.train(False)

    # ---- the contract -------------------------------------------------------------------------------
    def gift_parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        if self.is_gift:
            return self.module.gift_parameter_groups()
        from lerobot_policy_gift.gift import module_parameters

        return {"action_expert": module_parameters(self.module.model, gift_class(self.config.type).EXPERT_MODULES)}

    def freeze_for_finetune(self) -> list[nn.Parameter]:
        self.module.requires_grad_(False)
        trainable = [p for group in self.gift_parameter_groups().values() for p in group]
        for parameter in trainable:
            parameter.requires_grad_(True)
        return trainable

    def reset_episode(self, instruction: str, goal_image: np.ndarray | None = None, seed: int = 0) -> None:
        if self.is_gift and goal_image is None:
            raise ValueError("this GIFT policy needs a goal image at reset_episode, got None")
        if not self.is_gift and goal_image is not None:
            raise ValueError("this policy has no goal injector; pass goal_image=None")
        if self.is_gift:
            self.module.reset(goal=image_tensor(goal_image)[None])
        else:
            self.module.reset()
        self._episode = {"task": instruction, "queue": deque(), "generator": torch.Generator().manual_seed(seed)}

    @torch.inference_mode()
    def act(self, obs: dict) -> np.ndarray:
        if not self._episode:
            raise RuntimeError("call reset_episode() before act()")
        queue = self._episode["queue"]
        if not queue:
            frame = {IMAGE_KEY: image_tensor(obs["image"]), STATE_KEY: torch.as_tensor(obs["state"]),
                     "task": self._episode["task"]}
            if "wrist_image" in obs and WRIST_KEY in self.config.image_features:
                frame[WRIST_KEY] = image_tensor(obs["wrist_image"])
            c = self.config
            noise = torch.randn(1, c.chunk_size, c.max_action_dim, generator=self._episode["generator"])
            batch = self.preprocessor(frame)
            chunk = self.postprocessor(self.module.predict_action_chunk(batch, noise=noise.to(batch[STATE_KEY].device)))
            queue.extend(chunk[0, :c.n_action_steps].numpy())
        return queue.popleft().astype(np.float32)

    def compute_loss(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        """batch: a preprocessed lerobot batch. Flow-matching noise and time are drawn from `generator`
        (time ~ Beta(1.5, 1) by inverse CDF, as SmolVLA and π0 / π0.5 sample it), so a run is reproducible."""
        c, size = self.config, len(batch[STATE_KEY])
        noise = torch.randn(size, c.chunk_size, c.max_action_dim, generator=generator)
        time = torch.rand(size, generator=generator) ** (1 / 1.5) * 0.999 + 0.001
        device = batch[STATE_KEY].device
        return _forward(self.module, batch, noise.to(device), time.to(device))[0]

    def save_pretrained(self, directory: str | Path) -> Path:
        """lerobot's layout: config.json + model.safetensors, policy_preprocessor/postprocessor files, written by
        lerobot in place: callers save into a fresh folder and swap it in (gift_core.atomic.replace_dir)."""
        from lerobot_policy_gift import tiny_pi

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self.module.save_pretrained(directory)
        tiny_pi.mark_if_tiny(self.module, directory)
        self.preprocessor.save_pretrained(directory)
        self.postprocessor.save_pretrained(directory)
        return directory

    @classmethod
    def from_pretrained(cls, directory: str | Path) -> "LeRobotVLA":
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        _register_plugin()
        policy_type = json.loads((Path(directory) / "config.json").read_text())["type"]
        with _loading(directory, policy_type):
            policy = get_policy_class(policy_type).from_pretrained(str(directory))
        if not policy_type.startswith("gift_"):
            check_loaded(policy, directory)
        return cls(policy, *make_pre_post_processors(policy.config, pretrained_path=str(directory)))


def is_lerobot_checkpoint(directory: str | Path) -> bool:
    path = Path(directory) / "config.json"
    return path.exists() and json.loads(path.read_text()).get("type") in {*LEROBOT_BACKBONES.values(),
                                                                          *(f"gift_{t}" for t in LEROBOT_BACKBONES.values())}


def build_base(backbone: str, init: str, dataset_root: str | Path, vlm_dir: str | Path,
               fields: dict | None = None) -> LeRobotVLA:
    """The base policy of `backbone` for a dataset: lerobot's make_policy from `init` (scratch: the tiny build,
    its SmolVLM folder or π tokenizer written into vlm_dir), fresh processors normalised with the dataset's stats."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    if backbone not in LEROBOT_BACKBONES:
        raise ValueError(f"unknown lerobot backbone {backbone!r}; known: {sorted(LEROBOT_BACKBONES)}")
    policy_type = LEROBOT_BACKBONES[backbone]
    if policy_type in PI_TYPES and not _pi_families_available():
        raise RuntimeError(f"backbone {backbone!r} (lerobot's {policy_type}) needs lerobot >= 0.6 "
                           "(the Python 3.12 stack)")
    meta = LeRobotDatasetMetadata(f"gift/{Path(dataset_root).name}", root=dataset_root)
    if init == "scratch":
        config_class = PreTrainedConfig.get_choice_class(policy_type)
        scratch = {k: v for k, v in SCRATCH_FIELDS.items() if k in {f.name for f in dataclasses.fields(config_class)}}
        if policy_type in PI_TYPES:
            from lerobot_policy_gift import tiny_pi

            config = config_class(device=default_device(), **tiny_pi.POLICY_FIELDS, **scratch, **(fields or {}))
            with tiny_pi.tiny_backbone(policy_type):
                policy = make_policy(config, ds_meta=meta)
            tokenizer = tiny_pi.write_tokenizer(vlm_dir)
            return LeRobotVLA(policy, *tiny_pi.tiny_processors(policy.config, meta.stats, tokenizer))
        from lerobot_policy_gift.tiny_vlm import POLICY_FIELDS, write_tiny_smolvlm

        config = config_class(vlm_model_name=str(write_tiny_smolvlm(vlm_dir)), load_vlm_weights=False,
                              device=default_device(), **POLICY_FIELDS, **scratch, **(fields or {}))
        policy = make_policy(config, ds_meta=meta)
    else:
        config = PreTrainedConfig.from_pretrained(init)
        config = dataclasses.replace(config, input_features={}, output_features={}, pretrained_path=init,
                                     device=default_device(), **(fields or {}))
        with _loading(init, policy_type):
            policy = make_policy(config, ds_meta=meta)
        check_loaded(policy, init)
    return LeRobotVLA(policy, *make_pre_post_processors(policy.config, dataset_stats=meta.stats))


def _pi_families_available() -> bool:
    """Whether this lerobot offers the plugin's π families."""
    _register_plugin()
    from lerobot_policy_gift import PI_FAMILIES

    return PI_FAMILIES


def gift_config(base_config, **gift_fields):
    """The GIFT config of a base lerobot config: every base field kept, the GIFT ones added."""
    from lerobot.configs.policies import PreTrainedConfig

    _register_plugin()
    gift_class = PreTrainedConfig.get_choice_class(f"gift_{base_config.type}")
    kept = {f.name: getattr(base_config, f.name) for f in dataclasses.fields(base_config) if f.init}
    return gift_class(**{**kept, **gift_fields})


def convert_to_gift(base_dir: str | Path, out_dir: str | Path | None = None, **gift_fields) -> LeRobotVLA:
    """A GIFT policy from a base lerobot checkpoint (hub id or folder): Proj_g copies the base's projector,
    ZeroConv starts at zero, so it acts exactly as the base. Written to `out_dir` when given, atomically (the old
    folder stays until the new one is complete)."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    config = gift_config(PreTrainedConfig.from_pretrained(str(base_dir)), **gift_fields)
    policy = get_policy_class(config.type).from_pretrained(str(base_dir), config=config)
    preprocessor, postprocessor = make_pre_post_processors(config, pretrained_path=str(base_dir))
    converted = LeRobotVLA(policy, policy.gift_preprocessor(preprocessor), postprocessor)
    if out_dir is not None:
        with replace_dir(out_dir) as tmp:
            converted.save_pretrained(tmp)
    return converted


# features a full-size build is given (its state and action are padded to max_state_dim / max_action_dim anyway)
FULL_SIZE_CAMERA = "observation.images.base_0_rgb"


def build_full_size(policy_type: str, vlm_dir: str | Path, gift: bool = True, **gift_fields):
    """lerobot's default config of `policy_type` (smolvla, pi0, pi05) at full size on the meta device: every
    parameter's shape and dtype, no memory, no weights, no download, in seconds. In bf16 as each runs on a GPU:
    π's `dtype="bfloat16"` (lerobot keeps the vision tower, the projector and the norms float32), SmolVLA's
    every weight bf16 (lerobot loads its VLM from the hub in bf16). SmolVLA's VLM config (SmolVLM2-500M's, from
    code) goes into `vlm_dir`. For counting parameters and weight memory, not for running."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.factory import get_policy_class
    from lerobot.utils.constants import ACTION, OBS_STATE

    _register_plugin()
    name = f"gift_{policy_type}" if gift else policy_type
    config_class = PreTrainedConfig.get_choice_class(name)
    if policy_type == "smolvla":
        from lerobot_policy_gift.tiny_vlm import write_full_smolvlm

        config = config_class(vlm_model_name=str(write_full_smolvlm(vlm_dir)), device="cpu", **gift_fields)
    else:
        config = config_class(dtype="bfloat16", device="cpu", **gift_fields)
    config.input_features = {FULL_SIZE_CAMERA: PolicyFeature(FeatureType.VISUAL, (3, 224, 224)),
                             OBS_STATE: PolicyFeature(FeatureType.STATE, (8,))}
    config.output_features = {ACTION: PolicyFeature(FeatureType.ACTION, (7,))}
    config.device = "meta"   # after validation (lerobot accepts only real devices): the constructor's .to(device)
    default_dtype = torch.get_default_dtype()
    if policy_type == "smolvla":   # bf16 before GIFT copies the projector, as the GPU recipe runs it
        torch.set_default_dtype(torch.bfloat16)
    try:
        with torch.device("meta"):
            return get_policy_class(name)(config)
    finally:
        torch.set_default_dtype(default_dtype)
