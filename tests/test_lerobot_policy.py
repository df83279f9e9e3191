"""GIFT on lerobot's real SmolVLAPolicy, built tiny and offline (lerobot_policy_gift, gift_core.policies.lerobot_family).

The base is lerobot's own class on a tiny SmolVLM folder written by code; the demos are written by the
project's make_dataset code (record_demos + write_dataset)."""

import functools
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file
from torch.utils.checkpoint import checkpoint

from gift_core.policies import load_policy
from gift_core.policies.contract import PolicyContract
from gift_core.policies.lerobot_family import LeRobotVLA, build_base, convert_to_gift
from lerobot_helpers import (actions, check_round_trip, check_tabletop_rollouts,
                             check_training_goal_and_checkpointing, check_zeroconv_start, tabletop_scene,
                             trained_looking, training_batch, vision_calls, write_pick_dataset)

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    return write_pick_dataset(tmp_path_factory.mktemp("lerobot") / "tabletop")


@pytest.fixture(scope="module")
def base_dir(dataset_root):
    torch.manual_seed(0)
    base = build_base("smolvla", "scratch", dataset_root, dataset_root.parent / "tiny-smolvlm")
    return base.save_pretrained(dataset_root.parent / "base")


@pytest.fixture(scope="module")
def gift_dir(base_dir):
    convert_to_gift(base_dir, base_dir.parent / "gift")
    return base_dir.parent / "gift"


@pytest.fixture(scope="module")
def scene():
    return tabletop_scene()




def test_the_families_implement_the_contract(base_dir, gift_dir):
    from gift_core.policies import make_policy

    for policy in (load_policy(base_dir), load_policy(gift_dir), make_policy("mini-pi0")):
        assert isinstance(policy, PolicyContract)
    assert type(load_policy(gift_dir).module).__name__ == "GiftSmolVLAPolicy"
    assert type(load_policy(base_dir).module).__name__ == "SmolVLAPolicy"


def test_gift_acts_bit_identically_to_its_base_with_zeroconv_at_zero(base_dir, gift_dir, scene):
    check_zeroconv_start(base_dir, gift_dir, scene)


def test_goal_image_is_encoded_once_per_episode(gift_dir, base_dir, scene):
    def vision(module):
        return module.model.vlm_with_expert.get_vlm_model().vision_model

    obs, instruction, goal = scene   # 3 chunks of 4 executed steps, and the goal once
    assert vision_calls(base_dir, vision, obs, instruction, None) == 3
    assert vision_calls(gift_dir, vision, obs, instruction, goal) == 3 + 1


def test_training_goal_is_the_episodes_last_frame_and_survives_checkpointing(gift_dir, dataset_root):
    def checkpointing(module):
        module.model.embed_prefix = functools.partial(checkpoint, module.model.embed_prefix, use_reentrant=False)

    check_training_goal_and_checkpointing(gift_dir, dataset_root, checkpointing)


def test_a_training_batch_without_the_frame_axis_raises(gift_dir, dataset_root, scene):
    """Not the episode goal of an earlier reset: the goal camera must carry (frame t, goal frame)."""
    obs, instruction, goal = scene
    policy = LeRobotVLA.from_pretrained(gift_dir)
    policy.reset_episode(instruction, goal)          # an episode goal the loss could silently fall back to
    batch = training_batch(policy.train(), dataset_root)
    batch["observation.image"] = batch["observation.image"][:, 0]
    with pytest.raises(ValueError, match="GIFT training batch needs the goal camera"):
        policy.compute_loss(batch, torch.Generator().manual_seed(0))


def test_the_goal_image_follows_the_model_to_its_device(gift_dir, scene):
    """SmolVLA's image preparation leaves a tensor where it is: a CPU goal must still reach the vision tower on the
    model's device (the meta device stands in for CUDA; the tower's input is read, then the forward stopped, since
    transformers' SigLIP cannot run on meta)."""
    from gift_core.policies.lerobot_family import image_tensor

    class Reached(Exception):
        pass

    policy = LeRobotVLA.from_pretrained(gift_dir).module.to("meta")
    reached = []

    def record(module, args, kwargs):
        reached.append(kwargs["pixel_values"].device.type)
        raise Reached

    policy.model.vlm_with_expert.get_vlm_model().vision_model.register_forward_pre_hook(record, with_kwargs=True)
    with pytest.raises(Reached):
        policy.reset(goal=image_tensor(scene[2])[None])
    assert reached == ["meta"]


def test_a_bf16_vlm_gives_a_bf16_goal_path_that_resets_and_acts(dataset_root, scene, tmp_path):
    """load_vlm_weights=True loads the VLM in bf16 (as from the hub): Proj_g, its copy, and ZeroConv follow it."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot_policy_gift.tiny_vlm import POLICY_FIELDS, write_tiny_smolvlm

    torch.manual_seed(0)
    vlm = write_tiny_smolvlm(tmp_path / "vlm", weights=True)
    config = PreTrainedConfig.get_choice_class("gift_smolvla")(
        vlm_model_name=str(vlm), load_vlm_weights=True, device="cpu", chunk_size=8, n_action_steps=4, **POLICY_FIELDS)
    meta = LeRobotDatasetMetadata("gift/tabletop", root=dataset_root)
    policy = make_policy(config, ds_meta=meta)
    assert policy.model.gift.proj_g.modality_projection.proj.weight.dtype == torch.bfloat16
    assert policy.model.gift.zero_conv.weight.dtype == torch.bfloat16
    gift = trained_looking(LeRobotVLA(policy, *make_pre_post_processors(config, dataset_stats=meta.stats)))
    obs, instruction, goal = scene
    assert np.isfinite(actions(gift, obs, instruction, goal, steps=4)).all()


EXPERT = ("model.vlm_with_expert.lm_expert.", "model.action_in_proj.", "model.action_out_proj.",
          "model.action_time_mlp_in.", "model.action_time_mlp_out.")


@pytest.mark.parametrize("lora_rank", [0, 4])
def test_exactly_the_gift_parameters_are_trainable(base_dir, lora_rank):
    policy = convert_to_gift(base_dir, lora_rank=lora_rank)
    trainable = {n for n, p in policy.module.named_parameters() if p.requires_grad}
    gift = {n for n in trainable if n.startswith("model.gift.")}
    lora = {n for n in trainable if "lora_" in n}
    assert gift == {f"model.gift.{m}" for m in ("zero_conv.weight", "zero_conv.bias",
                                                  "proj_g.modality_projection.proj.weight")}
    assert all(n.startswith(EXPERT) for n in trainable - gift - lora)
    assert {n for n, _ in policy.module.named_parameters() if n.startswith(EXPERT)} <= trainable
    assert bool(lora) == bool(lora_rank)
    assert all(".text_model." in n and ("q_proj" in n or "v_proj" in n) for n in lora)
    groups = policy.gift_parameter_groups()
    assert sum(len(g) for g in groups.values()) == len(trainable)


def test_save_load_round_trip_and_loud_failures(gift_dir, scene, tmp_path):
    saved = check_round_trip(gift_dir, scene, tmp_path / "saved")

    weights = load_file(saved / "model.safetensors")
    for broken, message in ((lambda w: w.pop("model.gift.zero_conv.bias"), "Missing key"),
                            (lambda w: w.update({"model.gift.zero_conv.weight": torch.zeros(3, 3)}), "size mismatch")):
        damaged = dict(weights)
        broken(damaged)
        save_file(damaged, str(saved / "model.safetensors"))
        with pytest.raises(RuntimeError, match=message):
            LeRobotVLA.from_pretrained(saved)


def test_gift_and_base_rollouts_in_the_tabletop(base_dir, gift_dir, scene):
    check_tabletop_rollouts(base_dir, gift_dir, scene[2])


@pytest.mark.slow
def test_lerobot_train_trains_gift_for_two_steps(base_dir, dataset_root, tmp_path):
    """~35 s: lerobot's own training script, finding the plugin by itself (PYTHONPATH = repo root)."""
    out = tmp_path / "train"
    command = [sys.executable, "-m", "lerobot.scripts.lerobot_train", "--policy.type=gift_smolvla",
               f"--policy.pretrained_path={base_dir}", f"--policy.vlm_model_name={dataset_root.parent / 'tiny-smolvlm'}",
               "--policy.resize_imgs_with_padding=[64,64]", "--policy.num_vlm_layers=2", "--policy.chunk_size=8",
               "--policy.n_action_steps=4", "--policy.device=cpu", "--policy.push_to_hub=false",
               "--dataset.repo_id=gift/tabletop", f"--dataset.root={dataset_root}", "--steps=2", "--batch_size=2",
               "--num_workers=0", f"--output_dir={out}", "--save_freq=2", "--env_eval_freq=0", "--wandb.enable=false"]
    env = {**os.environ, "PYTHONPATH": str(REPO), "HF_HUB_OFFLINE": "1"}
    done = subprocess.run(command, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    trained = LeRobotVLA.from_pretrained(out / "checkpoints" / "last" / "pretrained_model")
    assert trained.is_gift and trained.module.model.gift.zero_conv.weight.abs().sum() > 0


@pytest.mark.slow   # ~5 s (make test-fast stays under 2 min)
def test_goal_information_of_a_lerobot_gift_policy(gift_dir, dataset_root):
    """goal_info's lerobot path (the stage's body for smolvla): with ZeroConv at zero the goal cannot matter, so
    the true, shuffled and no-information goals give equal errors; moved off zero, each goal gives its own, and
    the true goal's error is the one computed directly on the batches the policy trains on (LeRobotFrames: the
    goal slot holds the episode's last frame), with the same noise."""
    from gift_core.goal_info import CONDITIONS, lerobot_goal_information
    from gift_core.train import LeRobotFrames

    fresh = lerobot_goal_information(LeRobotVLA.from_pretrained(gift_dir), dataset_root, [0, 1], batch_size=512)
    assert fresh["true"] == fresh["shuffled"] == fresh["no_info"] and fresh["episodes"] == 2
    policy = trained_looking(LeRobotVLA.from_pretrained(gift_dir))
    moved = lerobot_goal_information(policy, dataset_root, [0, 1], batch_size=512)   # one batch: one noise draw
    assert len({moved[c] for c in CONDITIONS}) == 3 and moved["shuffled_within_task"]   # two pick episodes
    assert moved["frames"] == fresh["frames"] > 2

    frames = LeRobotFrames(dataset_root, [0, 1], policy)
    batch = frames.batch(torch.arange(len(frames)), use_goals=True)
    camera = policy.module.goal_camera
    goals = batch[camera][:, -1]
    assert not torch.equal(goals[0], goals[-1])   # two episodes, two goal images
    noise = torch.randn(len(frames), policy.config.chunk_size, policy.config.max_action_dim,
                        generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        predicted = policy.module.predict_action_chunk(batch, noise=noise)
    valid = ~batch["action_is_pad"]
    error = (predicted - batch["action"][..., :predicted.shape[-1]]).abs().mean(dim=-1)
    direct = float(((error * valid).sum(dim=1) / valid.sum(dim=1)).mean())
    assert moved["true"] == pytest.approx(direct, rel=1e-5)


def test_a_base_can_start_from_a_local_checkpoint(base_dir, dataset_root, tmp_path):
    """backbone_init = a folder (or a hub id): lerobot's make_policy loads its weights, the dataset gives the features."""
    started = build_base("smolvla", str(base_dir), dataset_root, tmp_path / "unused")
    saved = LeRobotVLA.from_pretrained(base_dir).module.state_dict()
    assert all(torch.equal(v, saved[k]) for k, v in started.module.state_dict().items())
    assert str(started.config.pretrained_path) == str(base_dir)


def crash_in_lerobots_save(monkeypatch):
    """lerobot's save_pretrained dies half-way through writing model.safetensors."""
    import lerobot.policies.pretrained as pretrained

    from test_atomic import half_then_fail

    def crash(model, filename, *args, **kwargs):
        save_file({k: v.contiguous() for k, v in model.state_dict().items()}, filename)
        half_then_fail(filename, Path(filename).read_bytes())

    monkeypatch.setattr(pretrained, "save_model_as_safetensor", crash)


def test_a_conversion_killed_mid_write_leaves_the_old_checkpoint(base_dir, tmp_path, monkeypatch):
    out = tmp_path / "gift"
    convert_to_gift(base_dir, out, lora_rank=2)
    old = load_file(out / "model.safetensors")
    crash_in_lerobots_save(monkeypatch)
    with pytest.raises(OSError, match="mid-write"):
        convert_to_gift(base_dir, out)
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == ["gift"]
    loaded = LeRobotVLA.from_pretrained(out)
    assert loaded.config.lora_rank == 2
    assert all(torch.equal(v, old[k]) for k, v in load_file(out / "model.safetensors").items())


@pytest.mark.slow
def test_a_finetune_killed_while_saving_keeps_its_checkpoint_and_resumes(base_dir, dataset_root, tmp_path, monkeypatch):
    """~12 s. The final save of train.fit (lerobot writes in place) is swapped in whole: killed mid-write, out_dir keeps
    the resumable checkpoint and no half model; the next run resumes from it."""
    from gift_core.config import TrainParams, VariantParams
    from gift_core.train import checkpoint_dir, checkpoints, finetune_lerobot

    out, params = tmp_path / "tuned", TrainParams(epochs=1, steps=2, batch_size=2, lr=1e-3, checkpoint_every=1)
    run = functools.partial(finetune_lerobot, base_dir, VariantParams(), dataset_root, [0], params, out, progress=False)
    assert not run(stop_after=1).finished
    crash_in_lerobots_save(monkeypatch)
    with pytest.raises(OSError, match="mid-write"):
        run()
    monkeypatch.undo()
    assert list(out.iterdir()) == [] and [p.name for p in checkpoints(checkpoint_dir(out))] == ["checkpoint-1"]
    resumed = run()
    assert resumed.finished and len(resumed.losses) == 1 and not checkpoint_dir(out).exists()
    assert LeRobotVLA.from_pretrained(out).is_gift
