"""Expert rollouts shared by the dataset stage (demonstrations) and the goal stage (GT goals)."""

from __future__ import annotations

import numpy as np
from tqdm.auto import tqdm

from gift_core.data.episodes import Episode
from gift_core.sim.base import EpisodeSpec
from gift_core.sim.registry import get_benchmark, make_env


def first_observation(spec: EpisodeSpec, image_size: int = 128, wrist_camera: bool = False):
    """The observation and info an episode starts from (what the goal editor sees)."""
    env = make_env(spec.benchmark, spec.task, spec.setting, image_size, wrist_camera)
    try:
        return env.reset(seed=spec.seed)
    finally:
        env.close()


def first_observations(specs: list[EpisodeSpec], image_size: int = 128, progress: bool = False) -> list[tuple[dict, dict]]:
    """`first_observation` of every spec, one env per (benchmark, task, setting) reset with each seed."""
    envs: dict[tuple, object] = {}
    try:
        out = []
        for spec in tqdm(specs, desc="first observations", disable=not progress, leave=False):
            key = (spec.benchmark, spec.task, spec.setting)
            if key not in envs:
                envs[key] = make_env(spec.benchmark, spec.task, spec.setting, image_size)
            out.append(envs[key].reset(seed=spec.seed))
        return out
    finally:
        for env in envs.values():
            env.close()


def run_expert(spec: EpisodeSpec, image_size: int = 128, wrist_camera: bool = False) -> Episode:
    """Roll the benchmark's scripted expert from `spec`; the terminal frame closes the episode."""
    bench = get_benchmark(spec.benchmark)
    env = make_env(spec.benchmark, spec.task, spec.setting, image_size, wrist_camera)
    try:
        obs, info = env.reset(seed=spec.seed)
        expert = bench.expert(env)
        frames, states, actions, wrists = [], [], [], []
        done = False
        while not done:
            action = np.asarray(expert(obs), dtype=np.float32)
            frames.append(obs["image"]); states.append(obs["state"]); actions.append(action)
            if wrist_camera:
                wrists.append(obs["wrist_image"])
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        hold = np.zeros_like(actions[-1]); hold[-1] = actions[-1][-1]
        frames.append(obs["image"]); states.append(obs["state"]); actions.append(hold)
        if wrist_camera:
            wrists.append(obs["wrist_image"])
        return Episode(
            images=np.stack(frames), states=np.stack(states).astype(np.float32),
            actions=np.stack(actions).astype(np.float32), instruction=info["instruction"],
            task=spec.task, success=bool(info["success"]), seed=spec.seed,
            wrist_images=np.stack(wrists) if wrist_camera else None,
        )
    finally:
        env.close()
