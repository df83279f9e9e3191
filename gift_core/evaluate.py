"""Evaluation rollouts: per-task success rate, mean episode length and per-step policy latency.

Trial i of every task uses seed `seed_offset + i` (the dataset uses `dataset.seed + i`, so a large
offset keeps evaluation episodes disjoint from training ones). Rollouts fan out over `workers` processes,
each loading the policy once; a tqdm bar tracks the episodes. The workers fork from multiprocessing's
forkserver, which imports this module and the policies (torch, MuJoCo, ...) once per process: each later
worker skips those imports (bench/worker_start.py), and, unlike a fork of the caller, inherits no thread.

Each worker steps `envs_per_worker` episodes in lockstep (`rollout_episodes`): one policy call per step
for all of them (`act_batch`: one image-encoder, trunk and head forward for the stacked batch), envs kept
and reset with the next seed instead of built per episode, and a frame rendered only on the steps where
the policy reads it (it executes action chunks open-loop). Each episode keeps its own noise generator
seeded by its seed, so the records equal those of `rollout`, the one-episode-at-a-time path.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections import defaultdict
from collections.abc import Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

from typing import TYPE_CHECKING

import numpy as np
from tqdm.auto import tqdm

from gift_core.sim.base import SETTINGS, EpisodeSpec, env_step
from gift_core.sim.registry import check_tasks, get_benchmark, make_env

if TYPE_CHECKING:   # torch and the policies load in the rollout workers only: the stage process just schedules
    from gift_core.policies import MiniVLA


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
            image_size: int = 128, max_steps: int | None = None, inspect=None) -> EpisodeResult:
    """One closed-loop episode of `policy` from `spec`: until success, the benchmark's step limit, or
    after `max_steps` steps when given. `inspect(env)`, when given, is called on the episode's last state."""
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
        if inspect is not None:
            inspect(env)
        return EpisodeResult(spec.key, spec.task, spec.setting, spec.seed, bool(info["success"]), length,
                             policy_seconds, goal_seconds, time.perf_counter() - episode_start)
    finally:
        env.close()


class OneAtATime:
    """The batched interface over a policy that only has reset_episode / act: one episode per wave."""

    def __init__(self, policy) -> None:
        self.policy = policy

    def reset_episodes(self, instructions, goal_images, seeds) -> None:
        (instruction,), (goal_image,), (seed,) = instructions, goal_images, seeds
        self.policy.reset_episode(instruction, goal_image, seed=seed)

    def act_batch(self, observations):
        return [None if obs is None else self.policy.act(obs) for obs in observations]

    def needs_images(self) -> list[bool]:
        return [True]


def batched(policy):
    """(policy with the batched interface, episodes per wave): the policy itself if it has act_batch."""
    return (policy, None) if hasattr(policy, "act_batch") else (OneAtATime(policy), 1)


def warm_up(policy, env, spec: EpisodeSpec, goal_image: np.ndarray | None) -> float:
    """Load the frozen encoders and run one step outside any timing, for every policy alike. Returns seconds."""
    start = time.perf_counter()
    obs, info = env.reset(seed=spec.seed)
    policy.reset_episode(info["instruction"], goal_image, seed=spec.seed)
    policy.act(obs)
    return time.perf_counter() - start


def rollout_episodes(policy, specs: list[EpisodeSpec], goals: Mapping[str, np.ndarray] | None = None,
                     image_size: int = 128, max_steps: int | None = None, envs_per_worker: int = 8,
                     progress: bool = False) -> tuple[list[EpisodeResult], float]:
    """Every spec, in waves of `envs_per_worker` episodes stepped in lockstep (see the module docstring).
    Returns the results in spec order and the warm-up seconds. A wave's policy time is shared equally
    among the episodes still running at each call."""
    policy_batch, wave_size = batched(policy)
    wave_size = wave_size or envs_per_worker
    goal_of = (lambda s: None) if goals is None else (lambda s: goals[s.key])
    pool: dict[tuple, list] = defaultdict(list)   # (task, setting) -> envs free for the next wave
    results: list[EpisodeResult] = []
    bar = tqdm(total=len(specs), desc=f"rollouts x{wave_size}", disable=not progress)
    warmup = 0.0
    try:
        for begin in range(0, len(specs), wave_size):
            wave = specs[begin:begin + wave_size]
            envs = [pool[(s.task, s.setting)].pop() if pool[(s.task, s.setting)]
                    else make_env(s.benchmark, s.task, s.setting, image_size) for s in wave]
            if begin == 0:
                warmup = warm_up(policy, envs[0], wave[0], goal_of(wave[0]))
            results.extend(_run_wave(policy_batch, envs, wave, [goal_of(s) for s in wave], max_steps))
            bar.update(len(wave))
            for env, spec in zip(envs, wave):
                pool[(spec.task, spec.setting)].append(env)
            later = {(s.task, s.setting) for s in specs[begin + wave_size:]}
            for key in [k for k in pool if k not in later]:
                for env in pool.pop(key):
                    env.close()
    finally:
        bar.close()
        for env in (e for envs in pool.values() for e in envs):
            env.close()
    return results, warmup


def _run_wave(policy, envs: list, specs: list[EpisodeSpec], goal_images: list, max_steps: int | None) -> list[EpisodeResult]:
    n = len(specs)
    env_seconds = [0.0] * n
    observations, instructions = [], []
    for i, (env, spec) in enumerate(zip(envs, specs)):
        start = time.perf_counter()
        obs, info = env.reset(seed=spec.seed)
        env_seconds[i] += time.perf_counter() - start
        observations.append(obs); instructions.append(info["instruction"])
    start = time.perf_counter()
    policy.reset_episodes(instructions, goal_images, [s.seed for s in specs])
    goal_seconds = [(time.perf_counter() - start) / n] * n
    policy_seconds = list(goal_seconds)
    lengths, success, active = [0] * n, [False] * n, [True] * n
    while any(active):
        start = time.perf_counter()
        actions = policy.act_batch([obs if running else None for obs, running in zip(observations, active)])
        share = (time.perf_counter() - start) / sum(active)
        render = policy.needs_images()
        for i in (i for i in range(n) if active[i]):
            policy_seconds[i] += share
            start = time.perf_counter()
            observations[i], _, terminated, truncated, info = env_step(envs[i], actions[i], render[i])
            env_seconds[i] += time.perf_counter() - start
            lengths[i] += 1
            success[i] = bool(info["success"])
            active[i] = not (terminated or truncated or lengths[i] == max_steps)
    return [EpisodeResult(s.key, s.task, s.setting, s.seed, success[i], lengths[i], policy_seconds[i],
                          goal_seconds[i], policy_seconds[i] + env_seconds[i]) for i, s in enumerate(specs)]


_WORKER: dict = {}


WORKER_START = "forkserver"   # or "spawn": every worker a fresh interpreter that imports everything itself
WORKER_PRELOAD = ["gift_core.evaluate", "gift_core.policies"]


def worker_context(preload: list[str] = WORKER_PRELOAD):
    context = multiprocessing.get_context(WORKER_START)
    if WORKER_START == "forkserver":
        context.set_forkserver_preload(preload)   # read when this process's forkserver starts
    return context


@contextmanager
def worker_pool(processes: int, initializer=None, initargs: tuple = (), preload: list[str] = WORKER_PRELOAD):
    """A Pool whose workers, once the work is done, finish and exit (close, join): a terminated one (Pool's own
    `with`) leaves its progress bar's semaphore to the resource tracker, which warns of a leak. On an error
    they are terminated."""
    pool = worker_context(preload).Pool(processes, initializer, initargs)
    try:
        yield pool
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def _init_worker(policy_dir: str, image_size: int, max_steps: int | None, envs_per_worker: int,
                 progress: bool) -> None:
    import torch

    from gift_core.policies import load_policy

    torch.set_num_threads(1)   # one core per worker: oversubscribed threads are many times slower
    _WORKER.update(policy=load_policy(policy_dir), image_size=image_size, max_steps=max_steps,
                   envs_per_worker=envs_per_worker, progress=progress)


def _run_jobs(job: tuple[list[EpisodeSpec], dict | None]) -> tuple[list[EpisodeResult], float]:
    specs, goals = job
    return rollout_episodes(_WORKER["policy"], specs, goals, _WORKER["image_size"], _WORKER["max_steps"],
                            _WORKER["envs_per_worker"], _WORKER["progress"])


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
             workers: int = 1, image_size: int = 128, max_steps: int | None = None, progress: bool = True,
             envs_per_worker: int = 8) -> dict:
    """Roll out the saved policy on every spec; `goals` maps EpisodeSpec.key -> uint8 (H, W, 3) goal image
    (None for base / baseline policies). Each of `workers` processes steps `envs_per_worker`
    episodes in lockstep. Returns `summarize(...)` plus the per-episode records and the warm-up seconds."""
    if goals is not None:
        missing = [s.key for s in specs if s.key not in goals]
        if missing:
            raise KeyError(f"no goal image for {len(missing)} episode(s), e.g. {missing[:3]}")
    ordered = sorted(specs, key=lambda s: (s.setting, s.task, s.seed))   # a worker's envs mostly share a task
    count = min(workers, len(ordered))
    parts = [ordered[w * len(ordered) // count:(w + 1) * len(ordered) // count] for w in range(count)]
    jobs = [(part, None if goals is None else {s.key: np.asarray(goals[s.key], dtype=np.uint8) for s in part})
            for part in parts]
    os.environ.setdefault("MUJOCO_GL", "egl")   # before the forkserver starts: it keeps the environment it had
    results, warmups = [], []
    initargs = (str(policy_dir), image_size, max_steps, envs_per_worker, progress)
    with worker_pool(len(jobs), _init_worker, initargs) as pool:
        for part, warmup in pool.imap_unordered(_run_jobs, jobs):
            results.extend(part); warmups.append(warmup)
    results.sort(key=lambda r: (r.setting, r.task, r.seed))
    return {**summarize(results), "records": [asdict(r) for r in results], "warmup_seconds": max(warmups)}
