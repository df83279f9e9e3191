"""Rollout videos: the same episode (task, setting, seed) played by several policies, side by side.

Each panel is one policy's front camera, labelled with the policy and, at the end, its outcome; a policy
that reads a goal shows the goal image in its panel's corner. Written as H.264 MP4 through imageio's
ffmpeg plugin (imageio-ffmpeg ships the ffmpeg binary).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
from PIL import Image, ImageDraw

from gift_core.policies import MiniVLA
from gift_core.sim.base import EpisodeSpec
from gift_core.sim.registry import make_env

PANEL = 256     # panel side in pixels (frames are upscaled to it); a multiple of 16, as H.264 wants
BANNER = 32     # label strip above each panel


@dataclass
class Recording:
    frames: list[np.ndarray]   # uint8 (H, W, 3) front-camera frames, the first after reset
    success: bool
    instruction: str


def record(policy: MiniVLA, spec: EpisodeSpec, goal_image: np.ndarray | None = None, image_size: int = 128,
           max_steps: int | None = None) -> Recording:
    """Play one closed-loop episode of `policy` and keep every observed frame."""
    env = make_env(spec.benchmark, spec.task, spec.setting, image_size)
    try:
        obs, info = env.reset(seed=spec.seed)
        policy.reset_episode(info["instruction"], goal_image, seed=spec.seed)
        frames, done = [obs["image"]], False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            frames.append(obs["image"])
            done = terminated or truncated or len(frames) - 1 == max_steps
        return Recording(frames, bool(info["success"]), info["instruction"])
    finally:
        env.close()


def panel(frame: np.ndarray, label: str, goal_image: np.ndarray | None = None) -> np.ndarray:
    """One labelled panel; the goal image (a quarter of the side) in the top-right corner if given."""
    image = Image.fromarray(frame).resize((PANEL, PANEL), Image.NEAREST)
    if goal_image is not None:
        inset = Image.fromarray(np.asarray(goal_image, dtype=np.uint8)).resize((PANEL // 4, PANEL // 4))
        framed = Image.new("RGB", (inset.width + 4, inset.height + 4), "white")
        framed.paste(inset, (2, 2))
        image.paste(framed, (PANEL - framed.width, 0))
    canvas = Image.new("RGB", (PANEL, PANEL + BANNER), "black")
    canvas.paste(image, (0, BANNER))
    ImageDraw.Draw(canvas).text((6, 8), label, fill="white")
    return np.asarray(canvas)


def side_by_side(recordings: dict[str, Recording], goals: dict[str, np.ndarray | None]) -> list[np.ndarray]:
    """Frames of the panels next to each other; a finished episode holds its last frame, now marked with
    its outcome, until the longest one ends."""
    length = max(len(r.frames) for r in recordings.values())
    video = []
    for t in range(length):
        panels = []
        for label, rec in recordings.items():
            done = t >= len(rec.frames) - 1
            outcome = (" - success" if rec.success else " - failure") if done else ""
            panels.append(panel(rec.frames[min(t, len(rec.frames) - 1)], label + outcome, goals.get(label)))
        video.append(np.concatenate(panels, axis=1))
    return video


def write_mp4(frames: list[np.ndarray], path: Path, fps: int = 10) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)   # atomic: a stopped stage leaves no half video
    imageio.mimwrite(tmp, frames, fps=fps, codec="libx264", quality=7, macro_block_size=16)
    tmp.replace(path)
    return path


def compare(policies: dict[str, MiniVLA], spec: EpisodeSpec, goal_image: np.ndarray | None, path: Path,
            image_size: int = 128, fps: int = 10, max_steps: int | None = None) -> dict[str, bool]:
    """Record `spec` with every policy (the goal image goes to those that read goals) into one MP4;
    returns each policy's success."""
    goals = {label: goal_image if policy.config.goal else None for label, policy in policies.items()}
    recordings = {label: record(policy, spec, goals[label], image_size, max_steps)
                  for label, policy in policies.items()}
    write_mp4(side_by_side(recordings, goals), path, fps)
    return {label: rec.success for label, rec in recordings.items()}
