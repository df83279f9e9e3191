"""GiftSmolVLAConfig: lerobot's SmolVLAConfig plus the GIFT goal pathway and optional LoRA on the VLM."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig

# Frames ahead of t the training goal is read from. LeRobotDataset clamps a delta index to the episode's
# last frame, so with any offset longer than an episode the goal is that episode's last frame.
GOAL_OFFSET = 1_000_000


@PreTrainedConfig.register_subclass("gift_smolvla")
@dataclass
class GiftSmolVLAConfig(SmolVLAConfig):
    # the camera GIFT injects the goal into (the third-person view); None: the first image feature
    goal_camera: str | None = None
    semantic_contrast: bool = True      # Proj_g sees F_g - F_t (False: F_g, the ablation)
    lora_rank: int = 0                  # > 0: peft LoRA on the VLM's text model (the paper's pi0.5 recipe)
    lora_alpha: float = 16.0
    lora_targets: list[str] = field(default_factory=lambda: ["q_proj", "v_proj"])

    def __post_init__(self):
        super().__post_init__()
        if self.lora_rank < 0:
            raise ValueError(f"lora_rank must be >= 0, got {self.lora_rank}")

    @property
    def observation_delta_indices(self) -> list:
        """Frame t and the episode's last frame (the training goal; policies read index 0 as the observation)."""
        return [0, GOAL_OFFSET]
