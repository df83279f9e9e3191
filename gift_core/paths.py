"""Where every stage reads and writes, relative to the working directory (the repo root under DVC)."""

from __future__ import annotations

from pathlib import Path

DATA = Path("data")
MODELS = Path("models")
GOALS = Path("goals")
METRICS = Path("metrics")
REPORTS = Path("reports")


def dataset_dir(benchmark: str) -> Path:
    return DATA / "datasets" / benchmark


def split_dir(benchmark: str) -> Path:
    return DATA / "split" / benchmark


def features_dir(benchmark: str) -> Path:
    """Cached frozen-encoder features (image feature maps, instruction embeddings)."""
    return DATA / "features" / benchmark


def policy_dir(benchmark: str, backbone: str, variant: str) -> Path:
    """Policies are trained per benchmark; variant "base" is the pretrained one, the others fine-tune it."""
    return MODELS / "policies" / benchmark / f"{backbone}-{variant}"


def editor_base_dir() -> Path:
    return MODELS / "editor" / "base"


def editor_lora_dir() -> Path:
    return MODELS / "editor" / "lora"


def editor_susie_dir() -> Path:
    return MODELS / "editor" / "susie"


def goal_cache_dir() -> Path:
    return GOALS / "cache"


def goal_index_path(source: str, seed: int) -> Path:
    """Maps each evaluation EpisodeSpec key to its goal's cache key."""
    return GOALS / "index" / f"{source}-{seed}.json"


def metrics_path(stage: str, name: str) -> Path:
    return METRICS / stage / f"{name}.json"
