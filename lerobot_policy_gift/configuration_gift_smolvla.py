"""GiftSmolVLAConfig: lerobot's SmolVLAConfig plus the GIFT goal pathway and optional LoRA on the VLM."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig

from lerobot_policy_gift.gift import GiftFields


@PreTrainedConfig.register_subclass("gift_smolvla")
@dataclass
class GiftSmolVLAConfig(GiftFields, SmolVLAConfig):
    pass
