"""LeRobot-backed VLAs behind the policy contract: lerobot's own policy class, its processors, its dataset.

A backbone here is a lerobot policy type: the base is that class (e.g. `SmolVLAPolicy`), its GIFT variant the
plugin's `gift_<type>` class (lerobot_policy_gift). Weights start from `init`: "scratch" (a tiny VLM config
written by code, random weights: the embedded stand-in), a hub id or a local checkpoint folder.
A pi05 family would be one more entry in LEROBOT_BACKBONES plus a GIFT class that names its projector
(`paligemma_with_expert.paligemma.model.multi_modal_projector`); it needs the lerobot 0.6.1 stack.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections import deque
from pathlib import Path

import numpy as np
import torch
from torch import nn

from gift_core.data.format import IMAGE_KEY, STATE_KEY, WRIST_KEY
from gift_core.policies import LEROBOT_BACKBONES
from gift_core.policies.contract import PolicyContract

# the tiny from-scratch build: action chunking as the mini families, on the tiny SmolVLM folder
SCRATCH_FIELDS = {"chunk_size": 8, "n_action_steps": 4, "num_steps": 10}
# a from-scratch base learns whole (its VLM is random), as the mini bases do
SCRATCH_TRAIN_FIELDS = {"freeze_vision_encoder": False, "train_expert_only": False}


def default_device() -> str:
    return "cuda" if torch.cuda.is_available() else "cpu"


def _register_plugin() -> None:
    import lerobot_policy_gift  # noqa: F401  registers gift_smolvla with lerobot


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
        from lerobot_policy_gift.modeling_gift_smolvla import EXPERT_MODULES

        return {"action_expert": [p for name in EXPERT_MODULES for p in self.module.model.get_submodule(name).parameters()]}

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
        (time ~ Beta(1.5, 1) by inverse CDF, as SmolVLA samples it), so a run is reproducible."""
        c, size = self.config, len(batch[STATE_KEY])
        noise = torch.randn(size, c.chunk_size, c.max_action_dim, generator=generator)
        time = torch.rand(size, generator=generator) ** (1 / 1.5) * 0.999 + 0.001
        device = batch[STATE_KEY].device
        return self.module.forward(batch, noise=noise.to(device), time=time.to(device))[0]

    def save_pretrained(self, directory: str | Path) -> Path:
        """lerobot's layout: config.json + model.safetensors, policy_preprocessor/postprocessor files."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self.module.save_pretrained(directory)
        self.preprocessor.save_pretrained(directory)
        self.postprocessor.save_pretrained(directory)
        return directory

    @classmethod
    def from_pretrained(cls, directory: str | Path) -> "LeRobotVLA":
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        _register_plugin()
        policy_type = json.loads((Path(directory) / "config.json").read_text())["type"]
        policy = get_policy_class(policy_type).from_pretrained(str(directory))
        return cls(policy, *make_pre_post_processors(policy.config, pretrained_path=str(directory)))


def is_lerobot_checkpoint(directory: str | Path) -> bool:
    path = Path(directory) / "config.json"
    return path.exists() and json.loads(path.read_text()).get("type") in {*LEROBOT_BACKBONES.values(),
                                                                          *(f"gift_{t}" for t in LEROBOT_BACKBONES.values())}


def build_base(backbone: str, init: str, dataset_root: str | Path, vlm_dir: str | Path,
               fields: dict | None = None) -> LeRobotVLA:
    """The base policy of `backbone` for a dataset: lerobot's make_policy from `init` (scratch: the tiny
    SmolVLM written into vlm_dir), fresh processors normalised with the dataset's stats."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    if backbone not in LEROBOT_BACKBONES:
        raise ValueError(f"unknown lerobot backbone {backbone!r}; known: {sorted(LEROBOT_BACKBONES)}")
    meta = LeRobotDatasetMetadata(f"gift/{Path(dataset_root).name}", root=dataset_root)
    if init == "scratch":
        from lerobot_policy_gift.tiny_vlm import POLICY_FIELDS, write_tiny_smolvlm

        config_class = PreTrainedConfig.get_choice_class(LEROBOT_BACKBONES[backbone])
        config = config_class(vlm_model_name=str(write_tiny_smolvlm(vlm_dir)), load_vlm_weights=False,
                              device=default_device(), **POLICY_FIELDS, **SCRATCH_FIELDS, **(fields or {}))
    else:
        config = PreTrainedConfig.from_pretrained(init)
        config = dataclasses.replace(config, input_features={}, output_features={}, pretrained_path=init,
                                     device=default_device(), **(fields or {}))
    policy = make_policy(config, ds_meta=meta)
    return LeRobotVLA(policy, *make_pre_post_processors(policy.config, dataset_stats=meta.stats))


def gift_config(base_config, **gift_fields):
    """The GIFT config of a base lerobot config: every base field kept, the GIFT ones added."""
    from lerobot.configs.policies import PreTrainedConfig

    _register_plugin()
    gift_class = PreTrainedConfig.get_choice_class(f"gift_{base_config.type}")
    kept = {f.name: getattr(base_config, f.name) for f in dataclasses.fields(base_config) if f.init}
    return gift_class(**{**kept, **gift_fields})


def convert_to_gift(base_dir: str | Path, out_dir: str | Path | None = None, **gift_fields) -> LeRobotVLA:
    """A GIFT policy from a base lerobot checkpoint (hub id or folder): Proj_g copies the base's projector,
    ZeroConv starts at zero, so it acts exactly as the base. Written to `out_dir` when given."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    config = gift_config(PreTrainedConfig.from_pretrained(str(base_dir)), **gift_fields)
    policy = get_policy_class(config.type).from_pretrained(str(base_dir), config=config)
    converted = LeRobotVLA(policy, *make_pre_post_processors(config, pretrained_path=str(base_dir)))
    if out_dir is not None:
        shutil.rmtree(out_dir, ignore_errors=True)
        converted.save_pretrained(out_dir)
    return converted
