"""GIFT on lerobot's π0 and π0.5 (PaliGemma with an action expert, lerobot >= 0.6): what both families share.

F_t is the output of `paligemma_with_expert.paligemma.model.vision_tower` ((B, 256, 1152) at full size), Proj_o
its `multi_modal_projector` (1152 -> 2048); `embed_image` of lerobot's PaliGemmaWithExpertModel is the wrapped
method. The GIFT processors take frame t of the state before π0.5 writes it into the prompt (gift.FrameTStep),
so train through a GIFT checkpoint's processors (`gift-convert` writes them).
"""

from __future__ import annotations

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import OBS_STATE

from lerobot_policy_gift import tiny_pi
from lerobot_policy_gift.gift import GiftPolicy, GoalInjection, with_frame_step, with_goal

PALIGEMMA = "paligemma_with_expert.paligemma.model"


class GiftPaliGemmaPolicy(GiftPolicy):
    """Mixed in before PI0Policy / PI05Policy."""
    PROJECTOR, TEXT_MODEL, EMBED_OWNER = f"{PALIGEMMA}.multi_modal_projector", f"{PALIGEMMA}.language_model", \
        "paligemma_with_expert"

    @staticmethod
    def embed_image_with_goal(paligemma_with_expert, injection: GoalInjection, image: torch.Tensor) -> torch.Tensor:
        """PaliGemmaWithExpertModel.embed_image (vision tower and projector in float32) plus the goal term for
        tagged images."""
        model = paligemma_with_expert.paligemma.model
        f_t = model.vision_tower(image.to(torch.float32)).last_hidden_state
        return with_goal(model.multi_modal_projector(f_t), f_t, image, injection).to(image.dtype)

    def vision_features(self, pixels: torch.Tensor) -> torch.Tensor:
        return self.model.get_submodule(f"{PALIGEMMA}.vision_tower")(pixels.to(torch.float32)).last_hidden_state

    def base_images(self, batch):
        return super()._preprocess_images(batch)

    def _preprocess_images(self, batch):
        return self.images_with_goal(batch)

    def gift_preprocessor(self, preprocessor):
        return with_frame_step(preprocessor)

    def forward(self, batch, reduction: str = "mean"):
        state = batch.get(OBS_STATE)
        if state is not None and state.ndim > 2:
            raise ValueError(f"the state reached the policy with a frame axis {tuple(state.shape)}: these processors "
                             "lack the GIFT frame step (gift.FrameTStep). Train from a GIFT checkpoint's processors "
                             "(`python -m tasks.cli gift-convert BASE OUT`, then --policy.pretrained_path=OUT)")
        return super().forward(batch, reduction=reduction)

    # ---- weights ------------------------------------------------------------------------------------
    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, **kwargs):
        """lerobot's generic loader (through the strict `_load_as_safetensor`), not π0's own, which swallows load
        errors; a tiny build's folder loads at its size."""
        with tiny_pi.loading(pretrained_name_or_path, cls.name):
            return PreTrainedPolicy.from_pretrained.__func__(cls, pretrained_name_or_path, **kwargs)

    @classmethod
    def checkpoint_state(cls, model, state: dict) -> dict:
        """lerobot's own key fixes for π checkpoints, then its `model.` prefix."""
        state = model._fix_pytorch_state_dict_keys(state, model.config)
        return {k if k.startswith("model.") else f"model.{k}": v for k, v in state.items()}

    def _save_pretrained(self, save_directory, *args, **kwargs) -> None:
        super()._save_pretrained(save_directory, *args, **kwargs)
        tiny_pi.mark_if_tiny(self, save_directory)
