"""Cached frozen-encoder features: every frame encoded once by MobileNetV2, every distinct instruction once
by MiniLM. Training runs on these (F_t for frame t; F_g = the features of the episode's last frame).

On disk (paths.features_dir): one `features.safetensors` holding
  image_features (N_frames, *FEATURE_SHAPE) float16, episode_starts (E,), episode_lengths (E,),
  text_embeddings (U, 384), instruction_ids (E,), with the instructions as JSON metadata.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from tqdm.auto import tqdm

from gift_core.data.episodes import Episode
from gift_core.atomic import write_file
from gift_core.encoders import FEATURE_SHAPE, encode_images, encode_texts

FEATURES_FILE = "features.safetensors"


@dataclass
class FeatureCache:
    image_features: torch.Tensor      # (N_frames, *FEATURE_SHAPE), all episodes' frames concatenated
    episode_starts: torch.Tensor      # (E,) index of each episode's first frame
    episode_lengths: torch.Tensor     # (E,)
    text_embeddings: torch.Tensor     # (U, 384), one row per distinct instruction
    instruction_ids: torch.Tensor     # (E,) row of text_embeddings for each episode
    instructions: list[str]           # (U,)

    def __len__(self) -> int:
        return len(self.episode_starts)

    def goal_frame(self, episode: int) -> int:
        """Index (into image_features) of the episode's last frame: its ground-truth goal."""
        return int(self.episode_starts[episode] + self.episode_lengths[episode] - 1)

    def check_matches(self, episodes: list[Episode]) -> None:
        """Fail loudly if these features were not computed from these episodes."""
        lengths = [len(e) for e in episodes]
        if lengths != self.episode_lengths.tolist():
            raise ValueError(f"feature cache does not match the episodes: {len(self)} cached episodes with "
                             f"lengths {self.episode_lengths.tolist()[:5]}..., got {len(episodes)} with {lengths[:5]}...")
        for i, episode in enumerate(episodes):
            if self.instructions[int(self.instruction_ids[i])] != episode.instruction:
                raise ValueError(f"feature cache instruction mismatch at episode {i}: {episode.instruction!r}")


def encode_episodes(episodes: list[Episode], batch_size: int = 64, dtype: torch.dtype = torch.float16,
                    progress: bool = False) -> FeatureCache:
    """Encode every frame once (batched, inference mode) and every distinct instruction once."""
    if not episodes:
        raise ValueError("encode_episodes: no episodes given")
    lengths = torch.tensor([len(e) for e in episodes])
    starts = torch.cumsum(lengths, 0) - lengths
    features = torch.empty(int(lengths.sum()), *FEATURE_SHAPE, dtype=dtype)
    for episode, start in zip(tqdm(episodes, desc="encode frames", disable=not progress), starts.tolist()):
        features[start:start + len(episode)] = encode_images(episode.images, batch_size).to(dtype)
    instructions = sorted({e.instruction for e in episodes})
    ids = torch.tensor([instructions.index(e.instruction) for e in episodes])
    return FeatureCache(features, starts, lengths, encode_texts(instructions).clone(), ids, instructions)


def save_features(cache: FeatureCache, directory: str | Path) -> Path:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tensors = {"image_features": cache.image_features, "episode_starts": cache.episode_starts,
               "episode_lengths": cache.episode_lengths, "text_embeddings": cache.text_embeddings,
               "instruction_ids": cache.instruction_ids}
    metadata = {"instructions": json.dumps(cache.instructions)}
    path = directory / FEATURES_FILE
    write_file(path, lambda tmp: save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp), metadata))
    return path


def load_features(directory: str | Path) -> FeatureCache:
    path = Path(directory) / FEATURES_FILE
    if not path.exists():
        raise FileNotFoundError(f"no feature cache at {path}; run build_features first")
    from safetensors import safe_open

    with safe_open(str(path), "pt") as handle:
        instructions = json.loads(handle.metadata()["instructions"])
    tensors = load_file(str(path))
    return FeatureCache(tensors["image_features"], tensors["episode_starts"], tensors["episode_lengths"],
                        tensors["text_embeddings"], tensors["instruction_ids"], instructions)


def build_features(episodes: list[Episode], directory: str | Path, batch_size: int = 64,
                   progress: bool = True) -> FeatureCache:
    """Encode `episodes` and save the cache to `directory` (the features stage body)."""
    cache = encode_episodes(episodes, batch_size, progress=progress)
    save_features(cache, directory)
    return cache


def episode_arrays(episodes: list[Episode]) -> tuple[np.ndarray, np.ndarray]:
    """All frames' states and actions, concatenated in cache order."""
    return np.concatenate([e.states for e in episodes]), np.concatenate([e.actions for e in episodes])
