"""Content-addressed goal cache and the goal stage's body.

An entry is `<cache>/<key[:2]>/<key>.png` plus a JSON sidecar `<key>.json`. The key hashes the observation
bytes, the instruction, the source name, the seed and the source's identity (editor base id and revision,
LoRA file hash, steps, alpha, inject_frac, ..., and a digest of the code and library versions that make the
goal). Writes go through gift_core.atomic.write_file, PNG first and sidecar last, under an exclusive lock
per key, so a present sidecar means a complete entry and two concurrent generators never interleave one
entry's files.
"""

from __future__ import annotations

import fcntl
import hashlib
import io
import json
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from PIL import Image
from tqdm.auto import tqdm

from gift_core.atomic import write_file
from gift_core.sim.base import EpisodeSpec
from gift_core.sim.rollout import first_observations

if TYPE_CHECKING:
    from gift_core.editor.sources import GoalSource

KEY_VERSION = 3   # 3: noise seeds no longer hash the source's identity (item_seed)


@dataclass(frozen=True)
class GoalRequest:
    spec: EpisodeSpec
    observation: np.ndarray            # uint8 (H, W, 3): the episode's first observation
    instruction: str
    seed: int                          # this item's own noise seed (item_seed)
    gt_goal: np.ndarray | None = None  # known GT goal (held-out triples); else the expert is rolled out


def observation_digest(observation: np.ndarray) -> str:
    digest = hashlib.sha256(f"{observation.dtype}{observation.shape}".encode())
    digest.update(np.ascontiguousarray(observation).tobytes())
    return digest.hexdigest()


def cache_key(observation: np.ndarray, instruction: str, source: str, seed: int, identity: dict) -> str:
    fields = {"version": KEY_VERSION, "observation": observation_digest(observation), "instruction": instruction,
              "source": source, "seed": seed, **identity}
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()


def item_seed(observation: np.ndarray, instruction: str, source: str, seed: int) -> int:
    """Per-goal noise seed: the cache key's fields less the source's identity, so a code or model change
    regenerates a goal with the same noise draw and commits compare models, not draws."""
    return int(cache_key(observation, instruction, source, seed, {})[:8], 16)


class GoalCache:
    def __init__(self, root: str | Path):
        self.root = Path(root)

    def paths(self, key: str) -> tuple[Path, Path]:
        if len(key) != 64 or any(c not in "0123456789abcdef" for c in key):
            raise ValueError(f"not a goal cache key: {key!r}")
        folder = self.root / key[:2]
        return folder / f"{key}.png", folder / f"{key}.json"

    def __contains__(self, key: str) -> bool:
        return self.paths(key)[1].exists()

    @contextmanager
    def _lock(self, key: str):
        png, _ = self.paths(key)
        png.parent.mkdir(parents=True, exist_ok=True)
        with open(png.with_suffix(".lock"), "w") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    def put(self, key: str, image: np.ndarray, meta: dict) -> bool:
        """Store one goal; False (and nothing written) if the entry already exists."""
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"a goal is a uint8 (H, W, 3) image, got {image.dtype} {image.shape}")
        png, sidecar = self.paths(key)
        with self._lock(key):
            if sidecar.exists():
                return False
            buffer = io.BytesIO()
            Image.fromarray(image).save(buffer, format="PNG")
            data = buffer.getvalue()
            write_file(png, data)
            meta = {**meta, "key": key, "png_sha256": hashlib.sha256(data).hexdigest(), "shape": list(image.shape)}
            write_file(sidecar, json.dumps(meta, indent=1, sort_keys=True).encode())
        return True

    def meta(self, key: str) -> dict:
        sidecar = self.paths(key)[1]
        if not sidecar.exists():
            raise KeyError(f"no goal cached under {key} in {self.root}")
        return json.loads(sidecar.read_text())

    def get(self, key: str) -> np.ndarray:
        meta = self.meta(key)
        png = self.paths(key)[0]
        data = png.read_bytes()
        if hashlib.sha256(data).hexdigest() != meta["png_sha256"]:
            raise ValueError(f"corrupt goal cache entry {png}: its hash does not match the sidecar")
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def episode_requests(specs: list[EpisodeSpec], image_size: int, progress: bool = True) -> list[tuple]:
    """(spec, first observation, instruction) of each evaluation episode (one env reset each, envs reused)."""
    observations = first_observations(specs, image_size, progress)
    return [(spec, obs["image"], info["instruction"]) for spec, (obs, info) in zip(specs, observations)]


def generate_goals(episodes: list[tuple], source: "GoalSource", seed: int, cache_dir: str | Path,
                   progress: bool = True, gt_goals: list[np.ndarray] | None = None) -> tuple[dict[str, str], dict]:
    """Fill the cache for every (spec, observation, instruction) episode; returns (spec.key -> cache key, stats).

    Hits are skipped, misses generated in batches of source.batch_size. The first two misses are generated
    alone and the second (warm) one is timed: that batch-1 latency, model loading excluded, is stored as
    `seconds_per_goal` in the sidecar of every entry this call writes.
    """
    cache = GoalCache(cache_dir)
    identity = source.identity()
    index, misses = {}, []
    bar = tqdm(total=len(episodes), desc=f"goals {source.name}-{seed}", disable=not progress)
    for i, (spec, observation, instruction) in enumerate(episodes):
        key = cache_key(observation, instruction, source.name, seed, identity)
        index[spec.key] = key
        if key in cache:
            bar.update()
        else:
            noise_seed = item_seed(observation, instruction, source.name, seed)
            misses.append(GoalRequest(spec, observation, instruction, noise_seed,
                                      None if gt_goals is None else gt_goals[i]))
    singles, latency = [], None
    for request in misses[:2]:
        started = time.perf_counter()
        singles.append(source.generate([request])[0])
        latency = time.perf_counter() - started
    batches = [(misses[:2], singles)] + [(misses[s : s + source.batch_size], None)
                                         for s in range(2, len(misses), source.batch_size)]
    written = 0
    for batch, goals in batches:
        for request, goal in zip(batch, source.generate(batch) if goals is None else goals):
            written += cache.put(index[request.spec.key], goal, {
                "spec": request.spec.key, "instruction": request.instruction, "source": source.name, "seed": seed,
                "identity": identity, "seconds_per_goal": latency})
            bar.update()
    bar.close()
    return index, {"episodes": len(episodes), "hits": len(episodes) - len(misses), "generated": written}


def seconds_per_goal(keys, cache_dir: str | Path) -> float | None:
    """Mean batch-1 generation latency stored with the entries (the same whether they were generated or hit)."""
    cache = GoalCache(cache_dir)
    values = [cache.meta(key).get("seconds_per_goal") for key in keys]
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def save_goal_index(index: dict[str, str], path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_file(path, json.dumps(index, indent=1, sort_keys=True).encode())


def load_goals(index_path: str | Path, cache_dir: str | Path) -> dict[str, np.ndarray]:
    """spec.key -> uint8 goal image, for every episode of a goal index."""
    index_path = Path(index_path)
    if not index_path.exists():
        raise FileNotFoundError(f"goal index missing: {index_path} (run the goals stage)")
    cache = GoalCache(cache_dir)
    return {spec_key: cache.get(key) for spec_key, key in json.loads(index_path.read_text()).items()}
