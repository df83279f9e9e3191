"""Evaluation rollouts: per-task success rate, mean episode length and per-step policy latency.

Trial i of every task uses seed `seed_offset + i` (the dataset uses `dataset.seed + i`, so a large
offset keeps evaluation episodes disjoint from training ones). Rollouts fan out over `workers` spawned
processes, each loading the policy once; a tqdm bar tracks the episodes.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from gift_core.policies import MiniVLA, load_policy
from gift_core.sim.base import SETTINGS, EpisodeSpec
from gift_core.sim.registry import check_tasks, get_benchmark, make_env


def eval_specs(benchmark: str, tasks: list[str], settings: list[str], trials_per_task: int,
               seed_offset: int) -> list[EpisodeSpec]:
    """Every (setting, task, trial) episode; trial i has seed seed_offset + i."""
    if trials_per_task < 1:
        raise ValueError(f"trials_per_task must be >= 1, got {trials_per_task}")
    unknown = [s for s in settings if s not in SETTINGS]
    if unknown:
        raise ValueError(f"unknown setting(s) {unknown}; valid settings: {list(SETTINGS)}")
    check_tasks(get_benchmark(benchmark), tasks)
    return [EpisodeSpec(benchmark, task, setting, seed_offset + i)
            for setting in settings for task in tasks for i in range(trials_per_task)]


@dataclass
class EpisodeResult:
    key: str
    task: str
    setting: str
    seed: int
    success: bool
    length: int
    policy_seconds: float      # total time inside policy.reset_episode + act over the episode
    goal_seconds: float        # of which: reset_episode (F_g and text encoded once)
    seconds: float             # wall time of the whole episode (simulator and policy)


def rollout(policy: MiniVLA, spec: EpisodeSpec, goal_image: np.ndarray | None = None,
            image_size: int = 128, max_steps: int | None = None) -> EpisodeResult:
    """One closed-loop episode of `policy` from `spec`: until success, the benchmark's step limit, or
    after `max_steps` steps when given."""
    env = make_env(spec.benchmark, spec.task, spec.setting, image_size)
    try:
        episode_start = time.perf_counter()
        obs, info = env.reset(seed=spec.seed)
        start = time.perf_counter()
        policy.reset_episode(info["instruction"], goal_image, seed=spec.seed)
        goal_seconds = time.perf_counter() - start
        policy_seconds, length, done = goal_seconds, 0, False
        while not done:
            start = time.perf_counter()
            action = policy.act(obs)
            policy_seconds += time.perf_counter() - start
            obs, _, terminated, truncated, info = env.step(action)
            length += 1
            done = terminated or truncated or length == max_steps
        return EpisodeResult(spec.key, spec.task, spec.setting, spec.seed, bool(info["success"]), length,
                             policy_seconds, goal_seconds, time.perf_counter() - episode_start)
    finally:
        env.close()


_WORKER: dict = {}


def _init_worker(policy_dir: str, image_size: int, max_steps: int | None) -> None:
    torch.set_num_threads(1)   # one core per worker: oversubscribed threads are many times slower
    _WORKER.update(policy=load_policy(policy_dir), image_size=image_size, max_steps=max_steps)


def _run_one(job: tuple[EpisodeSpec, np.ndarray | None]) -> EpisodeResult:
    spec, goal = job
    return rollout(_WORKER["policy"], spec, goal, _WORKER["image_size"], _WORKER["max_steps"])


def summarize(results: list[EpisodeResult]) -> dict:
    """Per setting and task: success rate, mean length; overall per setting (mean over tasks); mean
    per-step policy latency (act), mean reset latency (goal + text encoding) and mean episode wall time."""
    groups: dict[tuple[str, str], list[EpisodeResult]] = defaultdict(list)
    for result in results:
        groups[(result.setting, result.task)].append(result)
    per_task: dict[str, dict[str, dict]] = defaultdict(dict)
    for (setting, task), group in sorted(groups.items()):
        per_task[setting][task] = {"success_rate": float(np.mean([r.success for r in group])),
                                   "mean_length": float(np.mean([r.length for r in group])), "trials": len(group)}
    per_setting = {setting: {"success_rate": float(np.mean([t["success_rate"] for t in tasks.values()])),
                             "mean_length": float(np.mean([t["mean_length"] for t in tasks.values()]))}
                   for setting, tasks in per_task.items()}
    steps = sum(r.length for r in results)
    act_seconds = sum(r.policy_seconds - r.goal_seconds for r in results)
    return {"per_task": dict(per_task), "per_setting": per_setting, "episodes": len(results),
            "step_latency_ms": 1000 * act_seconds / max(steps, 1),
            "reset_latency_ms": 1000 * float(np.mean([r.goal_seconds for r in results])) if results else 0.0,
            "episode_seconds": float(np.mean([r.seconds for r in results])) if results else 0.0}


def evaluate(policy_dir: str | Path, specs: list[EpisodeSpec], goals: Mapping[str, np.ndarray] | None = None,
             workers: int = 1, image_size: int = 128, max_steps: int | None = None, progress: bool = True) -> dict:
    """Roll out the saved policy on every spec; `goals` maps EpisodeSpec.key -> uint8 (H, W, 3) goal image
    (None for base / baseline policies). Returns `summarize(...)` plus the per-episode records."""
    if goals is not None:
        missing = [s.key for s in specs if s.key not in goals]
        if missing:
            raise KeyError(f"no goal image for {len(missing)} episode(s), e.g. {missing[:3]}")
    jobs = [(spec, None if goals is None else np.asarray(goals[spec.key], dtype=np.uint8)) for spec in specs]
    context = multiprocessing.get_context("spawn")
    os.environ.setdefault("MUJOCO_GL", "egl")
    with context.Pool(workers, initializer=_init_worker, initargs=(str(policy_dir), image_size, max_steps)) as pool:
        results = list(tqdm(pool.imap_unordered(_run_one, jobs), total=len(jobs), desc=f"eval {Path(policy_dir).name}",
                            disable=not progress))
    results.sort(key=lambda r: (r.setting, r.task, r.seed))
    return {**summarize(results), "records": [asdict(r) for r in results]}
