"""GiftSmolVLAPolicy: lerobot's SmolVLAPolicy with the GIFT goal pathway (lerobot_policy_gift.gift) hooked into
SmolVLM's vision->language connector.

F_t is the output of `vlm_with_expert.vlm.model.vision_model` (frozen), Proj_o its `connector` (pixel shuffle +
modality projection); `embed_image` of lerobot's SmolVLMWithExpertModel is the wrapped method.
"""

from __future__ import annotations

import torch
from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
from lerobot.utils.constants import OBS_STATE

from lerobot_policy_gift.configuration_gift_smolvla import GiftSmolVLAConfig
from lerobot_policy_gift.gift import GiftPolicy, GoalInjection, with_goal

VLM = "vlm_with_expert.vlm.model"
EXPERT_MODULES = ("vlm_with_expert.lm_expert", "action_in_proj", "action_out_proj",
                  "action_time_mlp_in", "action_time_mlp_out")


class GiftSmolVLAPolicy(GiftPolicy, SmolVLAPolicy):
    config_class = GiftSmolVLAConfig
    name = "gift_smolvla"
    PROJECTOR, TEXT_MODEL, EMBED_OWNER = f"{VLM}.connector", f"{VLM}.text_model", "vlm_with_expert"
    EXPERT_MODULES = EXPERT_MODULES

    @staticmethod
    def embed_image_with_goal(vlm_with_expert, injection: GoalInjection, image: torch.Tensor) -> torch.Tensor:
        """SmolVLMWithExpertModel.embed_image (vision tower, then connector) plus the goal term for tagged images."""
        vlm = vlm_with_expert.get_vlm_model()
        f_t = vlm.vision_model(pixel_values=image.to(dtype=vlm.vision_model.dtype)).last_hidden_state
        return with_goal(vlm.connector(f_t), f_t, image, injection)

    def vision_features(self, pixels: torch.Tensor) -> torch.Tensor:
        vision = self.model.vlm_with_expert.get_vlm_model().vision_model
        return vision(pixel_values=pixels.to(dtype=vision.dtype)).last_hidden_state

    def base_images(self, batch):
        return super().prepare_images(batch)

    def prepare_images(self, batch):
        return self.images_with_goal(batch)

    def prepare_state(self, batch):
        state = batch[OBS_STATE]
        return super().prepare_state({OBS_STATE: state[:, 0] if state.ndim > 2 else state})

