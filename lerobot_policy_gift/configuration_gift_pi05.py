"""GiftPI05Config: lerobot's PI05Config plus the GIFT goal pathway and optional LoRA on the VLM (lerobot >= 0.6)."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.pi05.configuration_pi05 import PI05Config

from lerobot_policy_gift.gift import GiftFields


@PreTrainedConfig.register_subclass("gift_pi05")
@dataclass
class GiftPI05Config(GiftFields, PI05Config):
    pass
