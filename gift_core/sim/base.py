"""The benchmark contract every simulator adapter implements.

An environment follows gymnasium's API:
- `reset(seed=..., options=None) -> (obs, info)`; `step(action) -> (obs, reward, terminated, truncated, info)`.
- `obs` is a dict: "image" uint8 (H, W, 3) from the third-person camera, "state" float32 (state_dim,),
  and "wrist_image" uint8 (H, W, 3) when the wrist camera is on.
- `action` is float32 (7,): end-effector delta (dx, dy, dz, droll, dpitch, dyaw) in [-1, 1] (scaled by the
  benchmark to metres / radians per control step) and gripper in [-1, 1] (-1 open, +1 closed).
- `info` always has "instruction" (str), "task" (str: the task family or task name) and "success" (bool).
- `terminated` is True on success; `truncated` is True at `max_episode_steps`.
- Optionally `step(action, render=False)`: the same step with the camera images left out of `obs`
  (rollouts skip frames the policy will not read: `env_step`), and then `observation()`: the current
  observation, images included.
The same seed gives byte-identical frames and states.
"""

from __future__ import annotations

import functools
import inspect
from dataclasses import dataclass
from typing import Callable, Protocol

import gymnasium as gym
import numpy as np

SETTINGS = ("visual_matching", "variant_aggregation")
ACTION_DIM = 7

ExpertPolicy = Callable[[dict], np.ndarray]


@dataclass(frozen=True)
class EpisodeSpec:
    """One reproducible episode: a benchmark task, an evaluation setting and a seed."""

    benchmark: str
    task: str
    setting: str
    seed: int

    @property
    def key(self) -> str:
        return f"{self.benchmark}/{self.task}/{self.setting}/{self.seed}"


def observation_space(image_size: int, state_dim: int, wrist_camera: bool) -> gym.spaces.Dict:
    """The contract's observation dict: camera image(s) plus proprio state."""
    image = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
    spaces = {"image": image, "state": gym.spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)}
    if wrist_camera:
        spaces["wrist_image"] = image
    return gym.spaces.Dict(spaces)


def action_space() -> gym.spaces.Box:
    return gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)


def checked_action(action, dtype=np.float32) -> np.ndarray:
    """The 7-D action as an array clipped to [-1, 1]; a wrong shape raises ValueError."""
    action = np.asarray(action, dtype=dtype)
    if action.shape != (ACTION_DIM,):
        raise ValueError(f"action must have shape ({ACTION_DIM},), got {action.shape}")
    return np.clip(action, -1.0, 1.0)


@functools.lru_cache(maxsize=None)
def skips_render(env_class: type) -> bool:
    """Whether the env's step takes `render` (and so it has `observation()`)."""
    return "render" in inspect.signature(env_class.step).parameters


def env_step(env, action, render: bool):
    """env.step, leaving the frame unrendered where the env allows it and the caller will not read it."""
    return env.step(action) if render or not skips_render(type(env)) else env.step(action, render=False)


class Benchmark(Protocol):
    """What the registry hands out for each benchmark name."""

    name: str
    state_dim: int
    max_episode_steps: int

    def task_names(self) -> list[str]:
        """Every task (family) this benchmark offers."""

    def make_env(self, task: str, setting: str = "visual_matching", image_size: int = 128,
                 wrist_camera: bool = False) -> gym.Env:
        """A gymnasium env for one task. Unknown task or setting raises ValueError listing valid ones."""

    def expert(self, env: gym.Env) -> ExpertPolicy:
        """A scripted expert for `env` (privileged state allowed): obs -> action. Call after reset."""
