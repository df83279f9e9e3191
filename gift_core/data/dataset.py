"""Demonstration datasets in LeRobot format, written and read through the lerobot library."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable

import numpy as np

from gift_core.atomic import replace_dir
from gift_core.data.episodes import Episode
from gift_core.data.format import ACTION_KEY, FPS, IMAGE_KEY, STATE_KEY, WRIST_KEY


class DatasetError(RuntimeError):
    """A dataset that is missing or unreadable; the message names the file."""


def dataset_features(image_size: int, state_dim: int, wrist_camera: bool) -> dict:
    image = {"dtype": "image", "shape": (image_size, image_size, 3), "names": ["height", "width", "channel"]}
    features = {
        IMAGE_KEY: image,
        STATE_KEY: {"dtype": "float32", "shape": (state_dim,), "names": None},
        ACTION_KEY: {"dtype": "float32", "shape": (7,),
                     "names": ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]},
    }
    if wrist_camera:
        features[WRIST_KEY] = dict(image)
    return features


def write_dataset(episodes: Iterable[Episode], root: Path, *, repo_id: str, image_size: int, state_dim: int,
                  wrist_camera: bool = False, robot_type: str = "gift-mocap-gripper") -> int:
    """Write episodes with LeRobotDataset.create/add_frame/save_episode/finalize; returns the count.

    Writes into a temp folder swapped in at the end (gift_core.atomic.replace_dir), so an interrupted run
    leaves no half dataset.
    """
    import datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    datasets.disable_progress_bars()  # one bar per episode otherwise; the stage shows its own
    root = Path(root)
    with replace_dir(root) as partial:
        partial.rmdir()  # LeRobotDataset.create makes the folder itself
        dataset = LeRobotDataset.create(
            repo_id=repo_id, fps=FPS, features=dataset_features(image_size, state_dim, wrist_camera),
            root=partial, robot_type=robot_type, use_videos=False,
        )
        written = []  # (task family, seed) per episode: what LeRobot's metadata does not hold
        for episode in episodes:
            for t in range(len(episode)):
                frame = {IMAGE_KEY: episode.images[t], STATE_KEY: episode.states[t],
                         ACTION_KEY: episode.actions[t], "task": episode.instruction}
                if wrist_camera:
                    frame[WRIST_KEY] = episode.wrist_images[t]
                dataset.add_frame(frame)
            dataset.save_episode()
            written.append({"task": episode.task, "seed": episode.seed})
        dataset.finalize()
        if not written:
            raise DatasetError(f"no episodes to write to {root}")
        (partial / "meta" / "gift_episodes.json").write_text(json.dumps(written, indent=1))
    return len(written)


def _check_dataset(root: Path) -> None:
    info = root / "meta" / "info.json"
    if not info.exists():
        raise DatasetError(f"dataset missing: {info} does not exist (run the make_dataset stage)")
    try:
        json.loads(info.read_text())
    except json.JSONDecodeError as error:
        raise DatasetError(f"dataset corrupt: {info} is not valid JSON ({error})") from None


def open_dataset(root: Path):
    """Open a local LeRobotDataset, turning lerobot's low-level errors into ones that name the file."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    _check_dataset(root)
    try:
        return LeRobotDataset(repo_id=f"gift/{root.name}", root=root)
    except Exception as error:  # pyarrow / datasets errors: point at the broken files
        broken = _find_unreadable_parquet(root)
        where = broken or root
        raise DatasetError(f"dataset corrupt: cannot read {where}: {error}") from None


def _find_unreadable_parquet(root: Path) -> Path | None:
    import pyarrow.parquet as pq

    for path in sorted(root.rglob("*.parquet")):
        try:
            pq.read_metadata(path)
        except Exception:
            return path
    return None


def _to_uint8_images(column) -> np.ndarray:
    """LeRobot returns images as float CHW in [0, 1]; PNG storage is lossless, so rounding is exact."""
    import torch

    stacked = torch.stack(list(column)) if not isinstance(column, torch.Tensor) else column
    return (stacked.permute(0, 2, 3, 1) * 255.0).round().to(torch.uint8).numpy()


def load_episodes(root: Path, episode_indices: list[int] | None = None, images: bool = True) -> list[Episode]:
    """Read episodes back from a LeRobot dataset as in-memory Episodes (the task family comes from the sidecar).

    `images=False` reads states, actions and instructions only (`Episode.images` is then empty): the training
    stages read cached features, and decoding every PNG frame costs seconds per stage.
    """
    dataset = open_dataset(root)
    families = json.loads((Path(root) / "meta" / "gift_episodes.json").read_text())
    hf = dataset.hf_dataset
    numeric = hf.select_columns(["episode_index", "task_index", STATE_KEY, ACTION_KEY]).with_format("numpy")
    episode_column = np.asarray(numeric["episode_index"])
    tasks = dataset.meta.tasks
    if episode_indices is None:
        episode_indices = sorted(set(episode_column.tolist()))
    episodes = []
    for index in episode_indices:
        rows = np.flatnonzero(episode_column == index)
        if rows.size == 0:
            raise DatasetError(f"episode {index} not in dataset {root}")
        values = numeric[rows]
        instruction = tasks.index[tasks["task_index"] == int(values["task_index"][0])][0]
        frames, wrist = np.empty((0,), np.uint8), None
        if images:
            part = hf.select(rows.tolist())
            frames = _to_uint8_images(part[IMAGE_KEY])
            wrist = _to_uint8_images(part[WRIST_KEY]) if WRIST_KEY in part.column_names else None
        episodes.append(Episode(
            images=frames, states=np.asarray(values[STATE_KEY], dtype=np.float32),
            actions=np.asarray(values[ACTION_KEY], dtype=np.float32),
            instruction=instruction, task=families[index]["task"], success=True,
            seed=families[index]["seed"], wrist_images=wrist,
        ))
    return episodes
