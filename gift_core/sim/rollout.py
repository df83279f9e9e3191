"""Expert rollouts shared by the dataset stage (demonstrations) and the goal stage (GT goals)."""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
from tqdm.auto import tqdm

from gift_core.data.episodes import Episode
from gift_core.sim.base import EpisodeSpec, env_step, skips_render
from gift_core.sim.registry import get_benchmark, make_env


def first_observation(spec: EpisodeSpec, image_size: int = 128, wrist_camera: bool = False):
    """The observation and info an episode starts from (what the goal editor sees)."""
    env = make_env(spec.benchmark, spec.task, spec.setting, image_size, wrist_camera)
    try:
        return env.reset(seed=spec.seed)
    finally:
        env.close()


@contextmanager
def env_pool(image_size: int = 128):
    """spec -> an env of its (benchmark, task, setting), built on first use and closed on exit."""
    envs: dict[tuple, object] = {}

    def env_for(spec: EpisodeSpec):
        key = (spec.benchmark, spec.task, spec.setting)
        if key not in envs:
            envs[key] = make_env(spec.benchmark, spec.task, spec.setting, image_size)
        return envs[key]

    try:
        yield env_for
    finally:
        for env in envs.values():
            env.close()


def first_observations(specs: list[EpisodeSpec], image_size: int = 128, progress: bool = False) -> list[tuple[dict, dict]]:
    """`first_observation` of every spec, one env per (benchmark, task, setting) reset with each seed."""
    with env_pool(image_size) as env_for:
        return [env_for(spec).reset(seed=spec.seed)
                for spec in tqdm(specs, desc="first observations", disable=not progress, leave=False)]


def expert_goal_images(specs: list[EpisodeSpec], image_size: int = 128) -> list[np.ndarray]:
    """GT goals: the terminal frame of the expert's rollout from each spec (`run_expert(spec).goal_image`).
    Specs of one (benchmark, task, setting) share an env; where the env can skip rendering, only the
    terminal frame is drawn (the experts read privileged state, and a frame depends only on its state)."""
    with env_pool(image_size) as env_for:
        goals = []
        for spec in specs:
            env = env_for(spec)
            obs, _ = env.reset(seed=spec.seed)
            expert = get_benchmark(spec.benchmark).expert(env)
            render = not skips_render(type(env))
            done = False
            while not done:
                obs, _, terminated, truncated, _ = env_step(env, expert(obs), render)
                done = terminated or truncated
            goals.append(obs["image"] if render else env.observation()["image"])
        return goals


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
