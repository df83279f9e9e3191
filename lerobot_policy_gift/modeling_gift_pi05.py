"""GiftPI05Policy: lerobot's PI05Policy (π0.5) with the GIFT goal pathway (lerobot_policy_gift.paligemma)."""

from __future__ import annotations

from lerobot.policies.pi05.modeling_pi05 import PI05Policy

from lerobot_policy_gift.configuration_gift_pi05 import GiftPI05Config
from lerobot_policy_gift.paligemma import GiftPaliGemmaPolicy


class GiftPI05Policy(GiftPaliGemmaPolicy, PI05Policy):
    config_class = GiftPI05Config
    name = "gift_pi05"
    # the action expert (its unused lm_head left out) and its projections
    EXPERT_MODULES = ("paligemma_with_expert.gemma_expert.model", "action_in_proj", "action_out_proj",
                      "time_mlp_in", "time_mlp_out")
