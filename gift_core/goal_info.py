"""Goal information: does a goal-using policy read its goal? Measured offline on held-out episodes.

Every frame's action chunk is predicted three times, with three goals:
  true      F_g = the features of the episode's own last frame (its ground-truth goal);
  shuffled  F_g = the last frame of another held-out episode of the same task (of any task when the task
            has one held-out episode only);
  no_info   F_g = F_t (no goal information; GIFT's semantic contrast F_g - F_t is then 0).
The goal-information ratio is shuffled / true (frame-weighted), with a 95% bootstrap interval over episodes
resampled within task (gift_core.stats.ratio_interval), over all episodes and per task; a within-task
shuffle needs at least two held-out episodes per task (benchmarks.<name>.demos.held_out_per_task holds ten).
The error is the L1 distance to the demonstrated chunk in the policy's normalised action space ([-1, 1]),
beside the training loss. Diffusion / flow noise comes from one fixed seed per condition over the same
batches, so the three conditions are paired frame by frame. A policy that learned to read its goal has
true < shuffled; true == shuffled says the goal pathway carries nothing.

A lerobot GIFT policy (`lerobot_goal_information`) is measured the same way on goal images instead of
features: the goal camera's goal slot holds the episode's last frame, another episode's, or frame t itself
(F_g = F_t); the error is in lerobot's own normalised action space (the dataset's mean / std).
"""

from __future__ import annotations

from pathlib import Path

import torch

from gift_core.data.episodes import Episode
from gift_core.features import FeatureCache
from gift_core.policies import MiniVLA
from gift_core.stats import ratio_interval
from gift_core.train import FrameDataset

CONDITIONS = ("true", "shuffled", "no_info")
METRIC = "mean L1 action error, actions normalised to [-1, 1]"
LEROBOT_METRIC = "mean L1 action error, actions normalised by the dataset's mean and std (lerobot)"


def shuffled_partners(tasks: list[str]) -> list[int]:
    """For each episode, the next episode (cyclically) of the same task; of any task when alone in its task."""
    partners = []
    for i, task in enumerate(tasks):
        same = [j for j, t in enumerate(tasks) if t == task]
        pool = same if len(same) > 1 else list(range(len(tasks)))
        partners.append(pool[(pool.index(i) + 1) % len(pool)])
    return partners


def frame_goals(features: FeatureCache, partners: list[int]) -> torch.Tensor:
    """Per frame, the index of its goal frame when episode e takes the goal of episode partners[e]."""
    goals = [torch.full((int(n),), features.goal_frame(partners[e])) for e, n in enumerate(features.episode_lengths)]
    return torch.cat(goals)


def condition_errors(policy: MiniVLA, data: FrameDataset, goal_frames: torch.Tensor | None, seed: int,
                      batch_size: int) -> tuple[torch.Tensor, float]:
    """Per-frame L1 error and the mean loss with these goal frames (None: F_g = F_t)."""
    sample_noise, loss_noise = torch.Generator().manual_seed(seed), torch.Generator().manual_seed(seed + 1)
    errors, loss_sum = [], 0.0
    with torch.no_grad():
        for start in range(0, len(data), batch_size):
            index = torch.arange(start, min(start + batch_size, len(data)))
            batch = data.batch(index, use_goals=False)
            goal = batch["f_t"] if goal_frames is None else data.features.image_features[goal_frames[index]]
            batch["f_g"] = goal.float()
            predicted = policy.predict_chunk(batch["f_t"], batch["text"], batch["state"], batch["f_g"], sample_noise)
            target = policy.normalize_actions(batch["actions"]).clamp(-1, 1)
            errors.append((policy.normalize_actions(predicted) - target).abs().mean(dim=(1, 2)))
            loss_sum += policy.compute_loss(batch, loss_noise).item() * len(index)
    return torch.cat(errors), loss_sum / len(data)


def _summary(errors: dict, losses: dict, owner: torch.Tensor, tasks: list[str], partners: list[int],
             metric: str) -> dict:
    """The result of goal_information from each condition's per-frame errors; owner: each frame's episode."""
    result = {"metric": metric, "episodes": len(tasks), "frames": len(owner), "loss": losses}
    per_episode = {}
    for condition in CONDITIONS:
        result[condition] = float(errors[condition].mean())
        per_episode[condition] = torch.zeros(len(tasks)).index_add_(0, owner, errors[condition])   # sums; same lengths
    result["shuffled_worse_episodes"] = int((per_episode["shuffled"] > per_episode["true"]).sum())
    result["shuffled_within_task"] = all(tasks[p] == t and p != i for i, (t, p) in enumerate(zip(tasks, partners)))
    result["episode_tasks"] = tasks
    result["episode_errors"] = {c: [round(float(v), 6) for v in per_episode[c]] for c in CONDITIONS}   # summed
    result["ratios"] = ratios(per_episode, tasks)
    result["per_task"] = {task: ratios({c: v[[i for i, t in enumerate(tasks) if t == task]] for c, v in
                                        per_episode.items()}, [task] * tasks.count(task))
                          for task in sorted(set(tasks))}
    return result


def ratios(per_episode: dict, tasks: list[str]) -> dict:
    """shuffled / true and no_info / true action error (frame-weighted), each with its 95% bootstrap interval
    over episodes (resampled within task); per_episode: each condition's per-episode summed errors."""
    out = {}
    for condition in ("shuffled", "no_info"):
        interval = ratio_interval(per_episode[condition].numpy(), per_episode["true"].numpy(), tasks)
        out[f"{condition}_over_true"] = {"estimate": interval.estimate, "low": interval.low, "high": interval.high}
    return out


def goal_information(policy: MiniVLA, episodes: list[Episode], features: FeatureCache, seed: int = 0,
                     batch_size: int = 256) -> dict:
    """The three conditions' mean error and loss over every frame of `episodes` (with their cached features),
    and on how many episodes the shuffled goal gives a larger error than the true one."""
    if policy.injector is None:
        raise ValueError("goal_information needs a goal-using policy (one with a goal injector)")
    policy.eval()
    data = FrameDataset(episodes, features, policy.config.chunk_size)
    tasks = [e.task for e in episodes]
    partners = shuffled_partners(tasks)
    goals = {"true": data.goal_index, "shuffled": frame_goals(features, partners), "no_info": None}
    owner = torch.repeat_interleave(torch.arange(len(episodes)), features.episode_lengths)
    errors, losses = {}, {}
    for condition in CONDITIONS:
        errors[condition], losses[condition] = condition_errors(policy, data, goals[condition], seed, batch_size)
    return _summary(errors, losses, owner, tasks, partners, METRIC)


def lerobot_goal_information(policy, dataset_root, episodes: list[int], seed: int = 0, batch_size: int = 32) -> dict:
    """goal_information for a lerobot GIFT policy (a LeRobotVLA) on the LeRobot dataset's `episodes`, read as
    it trains (gift_core.train.LeRobotFrames: each frame's goal slot holds its episode's last frame)."""
    from torch.utils.data import default_collate

    from gift_core.data.dataset import load_episodes
    from gift_core.train import LeRobotFrames

    if not policy.is_gift:
        raise ValueError("lerobot_goal_information needs a GIFT policy (gift_<type>)")
    policy.eval()
    frames = LeRobotFrames(dataset_root, episodes, policy)
    camera, chunk = policy.module.goal_camera, policy.config.chunk_size
    episode_of = torch.as_tensor(frames.dataset.hf_dataset.select_columns("episode_index")["episode_index"]).tolist()
    ids = sorted(set(episode_of))
    first = [episode_of.index(e) for e in ids]
    owner = torch.as_tensor([ids.index(e) for e in episode_of])
    tasks = [e.task for e in load_episodes(Path(dataset_root), ids, images=False)]   # the task families
    partners = shuffled_partners(tasks)
    last_frames = torch.stack([frames.dataset[i][camera][-1] for i in first])   # each episode's goal image
    errors, losses = {}, {}
    for condition in CONDITIONS:
        sample_noise, loss_noise = torch.Generator().manual_seed(seed), torch.Generator().manual_seed(seed + 1)
        per_frame, loss_sum = [], 0.0
        for start in range(0, len(frames), batch_size):
            index = list(range(start, min(start + batch_size, len(frames))))
            raw = default_collate([frames.dataset[i] for i in index])
            if condition == "shuffled":
                raw[camera][:, -1] = last_frames[[partners[int(owner[i])] for i in index]]
            elif condition == "no_info":
                raw[camera][:, -1] = raw[camera][:, 0]
            batch = policy.preprocessor(raw)
            with torch.no_grad():
                noise = torch.randn(len(index), chunk, policy.config.max_action_dim, generator=sample_noise)
                predicted = policy.module.predict_action_chunk(batch, noise=noise.to(batch[camera].device))
                loss_sum += policy.compute_loss(batch, loss_noise).item() * len(index)
            target, valid = batch["action"], ~batch["action_is_pad"]
            error = (predicted - target[..., :predicted.shape[-1]]).abs().mean(dim=-1)
            per_frame.append(((error * valid).sum(dim=1) / valid.sum(dim=1).clamp(min=1)).cpu())
        errors[condition], losses[condition] = torch.cat(per_frame), loss_sum / len(frames)
    return _summary(errors, losses, owner, tasks, partners, LEROBOT_METRIC)
