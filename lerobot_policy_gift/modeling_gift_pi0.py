"""GiftPI0Policy: lerobot's PI0Policy (π0) with the GIFT goal pathway (lerobot_policy_gift.paligemma)."""

from __future__ import annotations

from lerobot.policies.pi0.modeling_pi0 import PI0Policy

from lerobot_policy_gift.configuration_gift_pi0 import GiftPI0Config
from lerobot_policy_gift.paligemma import GiftPaliGemmaPolicy


class GiftPI0Policy(GiftPaliGemmaPolicy, PI0Policy):
    config_class = GiftPI0Config
    name = "gift_pi0"
    # the action expert (its unused lm_head left out) and its projections
    EXPERT_MODULES = ("paligemma_with_expert.gemma_expert.model", "state_proj", "action_in_proj", "action_out_proj",
                      "action_time_mlp_in", "action_time_mlp_out")
