"""GiftPI0Config: lerobot's PI0Config plus the GIFT goal pathway and optional LoRA on the VLM (lerobot >= 0.6)."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.pi0.configuration_pi0 import PI0Config

from lerobot_policy_gift.gift import GiftFields


@PreTrainedConfig.register_subclass("gift_pi0")
@dataclass
class GiftPI0Config(GiftFields, PI0Config):
    pass
