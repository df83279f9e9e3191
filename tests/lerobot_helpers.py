"""Helpers shared by the tests of the LeRobot families (SmolVLA, π0 / π0.5): a scene, rollouts, a batch."""

from __future__ import annotations

import numpy as np
import torch

from gift_core.sim.registry import make_env

IMAGE_SIZE = 64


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
