"""GPU check of the lerobot GIFT policies: the device paths the CPU tests cannot reach.

    PYTHONPATH=$PWD MUJOCO_GL=egl HF_HUB_OFFLINE=1 python scripts/gpu_check.py [--families smolvla pi05 pi0]

Per family, on CUDA (`--device cpu` runs the same checks here, slowly): the tiny base built from code in bf16
(SmolVLA: its VLM loaded in bf16 as from the hub; π0 / π0.5: lerobot's dtype=bfloat16), saved and converted to
GIFT (ZeroConv then moved off zero, as after fine-tuning), and
- reset(goal=a CPU image) then 8 steps of act: finite actions (the goal reaches the model's device and dtype);
- one bf16 training step on a batch read with the GIFT delta indices: a finite loss, a nonzero ZeroConv
  gradient, ZeroConv's weights changed.
Prints PASS / FAIL per check and exits 1 on any FAIL. Needs the venv, MuJoCo (the demos) and about a minute.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import traceback
from pathlib import Path

import numpy as np
import torch


def build_gift(family: str, root: Path, work: Path):
    """The tiny base of `family` in bf16 on the default device, saved, converted to GIFT."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from gift_core.policies.lerobot_family import LeRobotVLA, SCRATCH_FIELDS, build_base, convert_to_gift, \
        default_device

    torch.manual_seed(0)
    if family == "smolvla":   # load_vlm_weights: the VLM arrives in bf16, as lerobot loads it from the hub
        from lerobot_policy_gift.tiny_vlm import POLICY_FIELDS, write_tiny_smolvlm

        config = PreTrainedConfig.get_choice_class("smolvla")(
            vlm_model_name=str(write_tiny_smolvlm(work / "vlm", weights=True)), load_vlm_weights=True,
            device=default_device(), chunk_size=SCRATCH_FIELDS["chunk_size"],
            n_action_steps=SCRATCH_FIELDS["n_action_steps"], **POLICY_FIELDS)
        meta = LeRobotDatasetMetadata(f"gift/{root.name}", root=root)
        policy = make_policy(config, ds_meta=meta)
        base = LeRobotVLA(policy, *make_pre_post_processors(config, dataset_stats=meta.stats))
    else:
        base = build_base(family, "scratch", root, work / "tokenizer", {"dtype": "bfloat16"})
    gift = convert_to_gift(base.save_pretrained(work / "base"))
    torch.nn.init.normal_(gift.module.model.gift.zero_conv.weight, std=0.5)
    return gift


def check_act(gift, scene) -> str:
    obs, instruction, goal = scene
    gift.eval().reset_episode(instruction, goal, seed=3)
    steps = np.stack([gift.act(obs) for _ in range(8)])
    assert np.isfinite(steps).all(), steps
    device = gift.module.model.gift.zero_conv.weight.device
    assert gift.module._episode_goal.device == device, (gift.module._episode_goal.device, device)
    return f"8 actions, F_g on {device} in {gift.module._episode_goal.dtype}"


def check_train_step(gift, root: Path) -> str:
    from gift_core.train import LeRobotFrames

    gift.train()
    trainable = gift.freeze_for_finetune()
    optimizer = torch.optim.AdamW(trainable, lr=1e-3)
    zero_conv = gift.module.model.gift.zero_conv.weight
    before = zero_conv.detach().clone()
    batch = LeRobotFrames(root, [0, 1], gift).batch(torch.arange(2), use_goals=True)
    device = zero_conv.device.type
    with torch.autocast(device, dtype=torch.bfloat16):
        loss = gift.compute_loss(batch, torch.Generator().manual_seed(0))
    loss.backward()
    assert torch.isfinite(loss), loss
    assert zero_conv.grad is not None and zero_conv.grad.abs().sum() > 0, "no gradient reached ZeroConv"
    optimizer.step()
    assert not torch.equal(zero_conv.detach(), before), "ZeroConv did not change"
    return f"loss {loss.item():.4f}, {sum(p.numel() for p in trainable)} trainable"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--families", nargs="*", default=["smolvla", "pi05", "pi0"])
    parser.add_argument("--device", default="cuda", help="cuda (the point) or cpu (to check this script)")
    args = parser.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        print("FAIL no CUDA device")
        return 1
    if args.device == "cpu":
        torch.cuda.is_available = lambda: False   # lerobot_family.default_device() then says cpu
    from gift_core.data.dataset import write_dataset
    from gift_core.data.record import record_demos
    from gift_core.sim.registry import make_env

    failed = 0
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "tabletop"
        episodes = list(record_demos("tabletop", ["pick"], setting="visual_matching", episodes_per_task=2,
                                     image_size=64, seed=0))
        write_dataset(episodes, root, repo_id="gift/tabletop", image_size=64, state_dim=episodes[0].states.shape[1])
        env = make_env("tabletop", "pick", "visual_matching", 64)
        obs, info = env.reset(seed=7)
        goal, _ = env.reset(seed=8)
        env.close()
        scene = (obs, info["instruction"], goal["image"])
        for family in args.families:
            try:
                gift = build_gift(family, root, Path(tmp) / family)
            except Exception:
                print(f"FAIL {family} build\n{traceback.format_exc()}")
                failed += 1
                continue
            for name, check in (("reset+act", lambda: check_act(gift, scene)),
                                ("bf16 train step", lambda: check_train_step(gift, root))):
                try:
                    print(f"PASS {family} {name}: {check()}")
                except Exception:
                    print(f"FAIL {family} {name}\n{traceback.format_exc()}")
                    failed += 1
    print("gpu_check:", "all passed" if not failed else f"{failed} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
