"""Rollout videos: the same episode (task, setting, seed) played by several policies, side by side.

Across the top: the instruction and a step counter. Each column is one policy: its name, its front
camera and, from the step it succeeds (or, failing, at its last step), a green or red border with the
outcome and the step. Below a policy that reads a goal, the goal image at the camera's size. Written as
H.264 MP4 through imageio-ffmpeg (which ships the ffmpeg binary).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import imageio_ffmpeg
import matplotlib
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from gift_core.atomic import write_file
from gift_core.policies import MiniVLA
from gift_core.sim.base import EpisodeSpec
from gift_core.sim.registry import make_env

PANEL = 256     # camera and goal side in pixels (frames are upscaled to it); a multiple of 16, as H.264 wants
HEADER = 48     # the instruction and the step counter, across the video
LABEL = 32      # the strip above each camera (policy, outcome) and each goal (its source)
BORDER = 6      # the outcome's frame around a camera
SUCCESS, FAILURE = (40, 200, 70), (220, 40, 40)


@dataclass
class Recording:
    frames: list[np.ndarray]   # uint8 (H, W, 3) front-camera frames, the first after reset
    success: bool              # at the last frame: the step it succeeded at, or its last step
    instruction: str
    goal: np.ndarray | None = None   # the goal image the policy read, if it reads one
    goal_source: str = ""

    @property
    def steps(self) -> int:
        return len(self.frames) - 1


def record(policy: MiniVLA, spec: EpisodeSpec, goal_image: np.ndarray | None = None, image_size: int = 128,
           max_steps: int | None = None, goal_source: str = "") -> Recording:
    """Play one closed-loop episode of `policy` and keep every observed frame (an episode ends at success)."""
    env = make_env(spec.benchmark, spec.task, spec.setting, image_size)
    try:
        obs, info = env.reset(seed=spec.seed)
        policy.reset_episode(info["instruction"], goal_image, seed=spec.seed)
        frames, done = [obs["image"]], False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            frames.append(obs["image"])
            done = terminated or truncated or len(frames) - 1 == max_steps
        return Recording(frames, bool(info["success"]), info["instruction"], goal_image, goal_source)
    finally:
        env.close()


@functools.cache
def font(size: int, bold: bool = False) -> ImageFont.FreeTypeFont:
    """DejaVu Sans, shipped with matplotlib: the same glyphs (✓ ✗ included) on every machine, offline."""
    name = "DejaVuSans-Bold.ttf" if bold else "DejaVuSans.ttf"
    return ImageFont.truetype(str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / name), size)


def fitted_lines(text: str, width: int, face: ImageFont.FreeTypeFont, lines: int = 2) -> list[str]:
    """`text` wrapped into at most `lines` lines of `width` pixels; an ellipsis ends what does not fit."""
    out, words = [], text.split()
    while words and len(out) < lines:
        line = words.pop(0)
        while words and face.getlength(f"{line} {words[0]}") <= width:
            line += " " + words.pop(0)
        out.append(line)
    if words:
        while out[-1] and face.getlength(out[-1] + " …") > width:
            out[-1] = out[-1][:-1]
        out[-1] += " …"
    return out


def header(instruction: str, step: int, last: int, width: int) -> Image.Image:
    strip = Image.new("RGB", (width, HEADER), (24, 24, 24))
    draw = ImageDraw.Draw(strip)
    counter = f"step {step} / {last}"
    counter_width = int(font(16, True).getlength(counter))
    draw.text((width - counter_width - 8, 4), counter, font=font(16, True), fill="white")
    for row, line in enumerate(fitted_lines(instruction, width - counter_width - 28, font(16))):
        draw.text((8, 4 + 20 * row), line, font=font(16), fill="white")
    return strip


def label_strip(text: str) -> Image.Image:
    strip = Image.new("RGB", (PANEL, LABEL), "black")
    ImageDraw.Draw(strip).text((6, 7), text, font=font(15, True), fill="white")
    return strip


def mark_outcome(camera: Image.Image, success: bool, step: int) -> None:
    """A border in the outcome's colour and a badge naming it and its step, at the camera's bottom left."""
    text, color = (f"✓ success at step {step}", SUCCESS) if success else (f"✗ failure at step {step}", FAILURE)
    draw = ImageDraw.Draw(camera)
    draw.rectangle([0, 0, PANEL - 1, PANEL - 1], outline=color, width=BORDER)
    right = BORDER + 12 + int(draw.textlength(text, font=font(15, True)))
    draw.rectangle([BORDER, PANEL - BORDER - 26, right, PANEL - BORDER - 1], fill=color)
    draw.text((BORDER + 6, PANEL - BORDER - 23), text, font=font(15, True), fill="white")


def column(rec: Recording, label: str, step: int, with_goal_row: bool) -> Image.Image:
    """One policy at `step`: a finished episode holds its last frame, marked with its outcome."""
    camera = Image.fromarray(rec.frames[min(step, rec.steps)]).resize((PANEL, PANEL), Image.NEAREST)
    if step >= rec.steps:
        mark_outcome(camera, rec.success, rec.steps)
    out = Image.new("RGB", (PANEL, (LABEL + PANEL) * (2 if with_goal_row else 1)), "black")
    out.paste(label_strip(label), (0, 0))
    out.paste(camera, (0, LABEL))
    if with_goal_row:
        if rec.goal is None:
            out.paste(label_strip("reads no goal"), (0, LABEL + PANEL))
        else:
            out.paste(label_strip(f"goal ({rec.goal_source})" if rec.goal_source else "goal"), (0, LABEL + PANEL))
            goal = Image.fromarray(np.asarray(rec.goal, dtype=np.uint8)).resize((PANEL, PANEL), Image.BILINEAR)
            out.paste(goal, (0, 2 * LABEL + PANEL))
    return out


def side_by_side(recordings: dict[str, Recording]) -> list[np.ndarray]:
    """The frames of a video of `recordings` (label -> recording of one episode) until the longest ends."""
    last = max(r.steps for r in recordings.values())
    with_goal_row = any(r.goal is not None for r in recordings.values())
    instruction = next(iter(recordings.values())).instruction
    width = PANEL * len(recordings)
    video = []
    for step in range(last + 1):
        columns = [column(rec, label, step, with_goal_row) for label, rec in recordings.items()]
        frame = Image.new("RGB", (width, HEADER + columns[0].height), "black")
        frame.paste(header(instruction, step, last, width), (0, 0))
        for index, image in enumerate(columns):
            frame.paste(image, (index * PANEL, HEADER))
        video.append(np.asarray(frame))
    return video


def write_mp4(frames: list[np.ndarray], path: Path, fps: int = 10) -> Path:
    """Atomically: a stopped stage leaves no half video (the temp file's name does not end in .mp4, so
    ffmpeg is told the container)."""
    def encode(tmp: Path) -> None:
        height, width = frames[0].shape[:2]
        writer = imageio_ffmpeg.write_frames(str(tmp), (width, height), fps=fps, codec="libx264", quality=7,
                                             macro_block_size=16, output_params=["-f", "mp4"])
        writer.send(None)
        for frame in frames:
            writer.send(np.ascontiguousarray(frame))
        writer.close()

    write_file(path, encode)
    return Path(path)
