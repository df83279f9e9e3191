"""Feasibility probe (issue #11): lerobot 0.6.1's real SmolVLAPolicy at tiny size, offline, on stock transformers.

Uses the tiny SmolVLM folder written by `lerobot_policy_gift.tiny_vlm` (the SmolVLA-family branch; put that
checkout on PYTHONPATH until it is merged). Run with the Python 3.12 venv, HF_HUB_OFFLINE=1:
    python scripts/probe_smolvla.py
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from probe_pi05 import ACTION, IMAGE, STATE, unit_stats  # noqa: E402

from lerobot.configs import FeatureType, PolicyFeature  # noqa: E402
from lerobot.policies.smolvla import SmolVLAConfig, SmolVLAPolicy  # noqa: E402
from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors  # noqa: E402
from lerobot_policy_gift.tiny_vlm import IMAGE_SIZE, POLICY_FIELDS, write_tiny_smolvlm  # noqa: E402

STATE_DIM, ACTION_DIM, CHUNK = 8, 7, 8


def main() -> None:
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        vlm = write_tiny_smolvlm(Path(tmp) / "vlm")
        config = SmolVLAConfig(
            input_features={IMAGE: PolicyFeature(FeatureType.VISUAL, (3, IMAGE_SIZE, IMAGE_SIZE)),
                            STATE: PolicyFeature(FeatureType.STATE, (STATE_DIM,))},
            output_features={ACTION: PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))},
            vlm_model_name=str(vlm), load_vlm_weights=False, chunk_size=CHUNK, n_action_steps=4,
            device="cpu", push_to_hub=False, **POLICY_FIELDS)
        start = time.perf_counter()
        policy = SmolVLAPolicy(config)
        print(f"built SmolVLAPolicy: {sum(p.numel() for p in policy.parameters()):,} params "
              f"in {time.perf_counter() - start:.2f}s")
        pre, post = make_smolvla_pre_post_processors(
            config, {STATE: unit_stats(STATE_DIM), ACTION: unit_stats(ACTION_DIM)})
        connector = policy.model.vlm_with_expert.vlm.model.connector
        captured = {}
        connector.register_forward_hook(lambda m, i, o: captured.__setitem__("connector", o))

        batch = pre({IMAGE: torch.rand(2, 3, IMAGE_SIZE, IMAGE_SIZE), STATE: torch.randn(2, STATE_DIM),
                     ACTION: torch.randn(2, CHUNK, ACTION_DIM), "task": ["pick the red cube", "stack the cubes"]})
        policy.train()
        noise, t = torch.randn(2, CHUNK, config.max_action_dim), torch.full((2,), 0.5)
        start = time.perf_counter()
        loss, _ = policy.forward(batch, noise=noise, time=t)
        loss.backward()
        print(f"forward+backward (batch 2): loss {loss.item():.4f} in {time.perf_counter() - start:.3f}s")
        print(f"Proj_o = vlm_with_expert.vlm.model.connector -> {tuple(captured['connector'].shape)}")
        assert policy.model.action_out_proj.weight.grad.abs().sum() > 0, "no gradient reached the action expert"
        print(f"connector trainable: {connector.modality_projection.proj.weight.requires_grad} "
              f"(train_expert_only={config.train_expert_only}, freeze_vision_encoder={config.freeze_vision_encoder})")

        # 0.4.4 read batch["actions_id_pad"] (a typo), so padding never masked; 0.6.1 reads action_is_pad
        with torch.no_grad():
            padded = dict(batch, action_is_pad=torch.arange(CHUNK).expand(2, CHUNK) >= 4)
            masked, _ = policy.forward(padded, noise=noise, time=t)
        print(f"loss with the last 4 steps marked padded: {masked.item():.4f} (unmasked {loss.item():.4f})")
        assert masked.item() != loss.item(), "action_is_pad had no effect"

        policy.eval()
        with torch.no_grad():
            chunk = post(policy.predict_action_chunk(batch))
        print(f"predict_action_chunk -> {tuple(chunk.shape)}")
        policy.save_pretrained(Path(tmp) / "ckpt")
        loaded = SmolVLAPolicy.from_pretrained(Path(tmp) / "ckpt")
        differ = [k for k, v in policy.state_dict().items() if not torch.equal(v, loaded.state_dict()[k])]
        print(f"from_pretrained round trip: {len(policy.state_dict())} tensors, {len(differ)} differ")
        assert not differ, differ[:5]
    print("SMOLVLA PROBE OK")


if __name__ == "__main__":
    main()
