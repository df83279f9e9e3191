"""Helpers shared by the tests of the LeRobot families (SmolVLA, π0 / π0.5): a scene, rollouts, a batch."""

from __future__ import annotations

import numpy as np
import torch

from gift_core.sim.registry import make_env

IMAGE_SIZE = 64


def write_pick_dataset(root):
    """Two tabletop pick demos, written as the LeRobotDataset `gift/tabletop` under `root` by make_dataset's code."""
    from gift_core.data.dataset import write_dataset
    from gift_core.data.record import record_demos

    episodes = list(record_demos("tabletop", ["pick"], setting="visual_matching", episodes_per_task=2,
                                 image_size=IMAGE_SIZE, seed=0))
    write_dataset(episodes, root, repo_id="gift/tabletop", image_size=IMAGE_SIZE, state_dim=episodes[0].states.shape[1])
    return root


def tabletop_scene():
    """(observation, instruction, goal image): the goal is another scene's frame, so it differs from the observation."""
    env = make_env("tabletop", "pick", "visual_matching", IMAGE_SIZE)
    obs, info = env.reset(seed=7)
    goal, _ = env.reset(seed=8)
    env.close()
    return obs, info["instruction"], goal["image"]


def actions(policy, obs, instruction, goal=None, steps=8, seed=3):
    policy.eval().reset_episode(instruction, goal, seed=seed)
    return np.stack([policy.act(obs) for _ in range(steps)])


def trained_looking(policy):
    """ZeroConv moved off zero, as after fine-tuning."""
    torch.manual_seed(1)
    torch.nn.init.normal_(policy.module.model.gift.zero_conv.weight, std=0.5)
    return policy


def training_batch(policy, dataset_root, size=2):
    """The first `size` frames of the dataset through the policy's delta timestamps and preprocessor."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from torch.utils.data import default_collate

    dataset = LeRobotDataset("gift/tabletop", root=dataset_root,
                             delta_timestamps=resolve_delta_timestamps(policy.config, LeRobotDataset(
                                 "gift/tabletop", root=dataset_root).meta))
    return policy.preprocessor(default_collate([dataset[i] for i in range(size)]))


def vision_calls(directory, vision_tower, obs, instruction, goal, steps=12) -> int:
    """How many times the policy saved in `directory` runs its vision tower (`vision_tower(module)`) over
    `steps` executed steps of one episode."""
    from gift_core.policies.lerobot_family import LeRobotVLA

    policy = LeRobotVLA.from_pretrained(directory)
    calls = []
    vision_tower(policy.module).register_forward_hook(lambda *args: calls.append(1))
    actions(policy, obs, instruction, goal, steps=steps)
    return len(calls)


def check_training_goal_and_checkpointing(gift_dir, dataset_root, enable_checkpointing):
    """A training batch carries (frame t, the episode's last frame) on the goal camera, and ZeroConv's gradient is
    the same with `enable_checkpointing(module)` on: the re-run in backward keeps the goal tag."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from gift_core.policies.lerobot_family import LeRobotVLA

    policy = trained_looking(LeRobotVLA.from_pretrained(gift_dir)).train()
    batch = training_batch(policy, dataset_root)
    frames = LeRobotDataset("gift/tabletop", root=dataset_root)
    last = frames.meta.episodes[0]["dataset_to_index"] - 1
    assert torch.equal(batch["observation.image"][0, 1], frames[last]["observation.image"])
    assert torch.equal(batch["observation.image"][1, 0], frames[1]["observation.image"])

    def zero_conv_grad():
        policy.module.zero_grad()
        policy.compute_loss(batch, torch.Generator().manual_seed(0)).backward()
        return policy.module.model.gift.zero_conv.weight.grad.clone()

    plain = zero_conv_grad()
    enable_checkpointing(policy.module)
    assert plain.abs().sum() > 0
    assert torch.allclose(zero_conv_grad(), plain)
    return batch


def check_zeroconv_start(base_dir, gift_dir, scene):
    """GIFT acts bit-identically to its base while ZeroConv (and LoRA's B) are zero, and not once ZeroConv moved."""
    from gift_core.policies.lerobot_family import LeRobotVLA, convert_to_gift

    obs, instruction, goal = scene
    base = actions(LeRobotVLA.from_pretrained(base_dir), obs, instruction)
    assert np.array_equal(base, actions(LeRobotVLA.from_pretrained(gift_dir), obs, instruction, goal))
    lora = convert_to_gift(base_dir, lora_rank=4)
    assert np.array_equal(base, actions(lora, obs, instruction, goal))
    moved = trained_looking(LeRobotVLA.from_pretrained(gift_dir))
    assert not np.array_equal(base, actions(moved, obs, instruction, goal))


def check_round_trip(gift_dir, scene, folder):
    """A trained-looking GIFT policy saved to `folder` loads with the same weights and actions; returns `folder`."""
    from gift_core.policies.lerobot_family import LeRobotVLA

    obs, instruction, goal = scene
    policy = trained_looking(LeRobotVLA.from_pretrained(gift_dir))
    saved = policy.save_pretrained(folder)
    loaded = LeRobotVLA.from_pretrained(saved)
    for (name, a), (_, b) in zip(policy.module.state_dict().items(), loaded.module.state_dict().items()):
        assert torch.equal(a, b), name
    assert np.array_equal(actions(policy, obs, instruction, goal), actions(loaded, obs, instruction, goal))
    return saved


def check_tabletop_rollouts(base_dir, gift_dir, goal):
    """The base (no goal) and GIFT (goal `goal`) policies, through load_policy, roll out 8 tabletop steps."""
    from gift_core.evaluate import rollout
    from gift_core.policies import load_policy
    from gift_core.sim.base import EpisodeSpec

    spec = EpisodeSpec("tabletop", "pick", "visual_matching", 7)
    for directory, episode_goal in ((base_dir, None), (gift_dir, goal)):
        result = rollout(load_policy(directory), spec, episode_goal, image_size=IMAGE_SIZE, max_steps=8)
        assert result.length == 8 and result.policy_seconds > 0
