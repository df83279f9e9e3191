"""Stage features: encode every train-split frame once with the frozen MobileNetV2 (and instructions with MiniLM)."""

from __future__ import annotations

from prefect import task

from gift_core import paths
from gift_core.config import Params, benchmark_spec
from gift_core.data.dataset import load_episodes
from gift_core.data.split import read_manifest
from gift_core.features import build_features
from tasks.tracking import stage_run


def train_episodes(benchmark: str, images: bool = True):
    """The train split's episodes, in manifest order (the order the feature cache follows)."""
    manifest = read_manifest(paths.split_dir(benchmark))
    return load_episodes(paths.dataset_dir(benchmark), manifest["train"], images=images)


@task(name="features")
def features(params: Params, benchmark: str) -> dict:
    benchmark_spec(params, benchmark)
    with stage_run(params, "features", f"features-{benchmark}", tags={"benchmark": benchmark}):
        episodes = train_episodes(benchmark)
        cache = build_features(episodes, paths.features_dir(benchmark))
        return {"episodes": len(cache), "frames": int(cache.episode_lengths.sum())}
