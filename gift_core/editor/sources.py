"""Goal sources, registered by name, for the paper's "better editing helps" table.

- ours:     the full pipeline (in-context prompt, inversion, structure injection, LoRA), editor.steps steps;
- ours_filtered: ours with goals.filter.candidates candidates per episode at different seeds, the one the
            goal scorer (gift_core/editor/filter.py, trained on the training triples) ranks best kept;
- turbo:    the same with editor.turbo_steps steps (the injection fraction is kept);
- susie:    the IP2P-style editor of susie.py (raw instruction, no diptych / inversion / injection);
- degraded: a deliberately corrupted goal, per goals.degraded: `blur_noise` blurs and noises the GT goal;
            `other_task` is the GT goal of the same seed and setting in a different task family;
- gt:       the last frame of the expert demo from the same initial state.

The editors (diffusers) are imported where a source is built, so naming the sources (config validation) is cheap.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from PIL import Image, ImageFilter

from gift_core.config import EditorParams
from gift_core.editor.io import code_digest, file_sha256, folder_sha256, versions
from gift_core.goals import GoalRequest
from gift_core.sim.registry import get_benchmark
from gift_core.sim.rollout import expert_goal_images

BLUR_RADIUS_FRACTION = 1 / 32   # Gaussian blur radius, as a fraction of the image side
NOISE_STD = 40.0                # additive Gaussian noise on uint8 values

# What code (gift_core/<part>) and which libraries produce each kind of goal: part of every cache key.
EDITOR_CODE = (("editor",), ("diffusers", "peft", "torch", "transformers"))
SIM_CODE = (("sim",), ("mujoco", "metaworld"))
DEGRADED_CODE = (("sim", "editor/sources.py"), ("mujoco", "metaworld", "numpy", "pillow"))


@dataclass(frozen=True)
class SourceContext:
    """Everything a source may need; each factory takes what it uses."""

    editor: EditorParams
    base: str | Path = ""              # FluxFillPipeline folder or hub id
    lora_dir: str | Path | None = None
    susie_dir: str | Path | None = None
    degraded: str = "blur_noise"
    device: str | None = None
    candidates: int = 4                # ours_filtered: candidates per goal
    scorer_dir: str | Path | None = None


class GoalSource(ABC):
    name: str = ""
    batch_size: int = 16

    @abstractmethod
    def identity(self) -> dict:
        """What, besides observation, instruction, source and seed, determines this source's goals."""

    @abstractmethod
    def generate(self, requests: list[GoalRequest]) -> list[np.ndarray]:
        """One uint8 goal per request, at the observation's size."""


SOURCES: dict[str, Callable[[SourceContext], GoalSource]] = {}


def register(name: str):
    def decorate(factory):
        SOURCES[name] = factory
        return factory
    return decorate


def build_source(name: str, context: SourceContext) -> GoalSource:
    if name not in SOURCES:
        raise ValueError(f"unknown goal source {name!r}; registered: {sorted(SOURCES)}")
    source = SOURCES[name](context)
    source.name = name
    return source


def hub_revision(repo_id: str, cache_dir: str | Path | None = None) -> str | None:
    """The commit of repo_id's snapshot in the local Hugging Face cache (what from_pretrained loads), if any."""
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import LocalEntryNotFoundError

    try:
        return Path(snapshot_download(repo_id, local_files_only=True, cache_dir=cache_dir)).name
    except LocalEntryNotFoundError:
        return None


def model_id(base: str | Path, cache_dir: str | Path | None = None) -> str:
    """A local folder by its content hash; a hub id with the revision of its cached snapshot."""
    if Path(base).is_dir():
        return f"sha256:{folder_sha256(Path(base))}"
    return f"{base}@{hub_revision(str(base), cache_dir) or 'unresolved'}"


def _identity(code: tuple, base=None, lora=None, steps=None, alpha=None, inject_frac=None, **extra) -> dict:
    parts, libraries = code
    return {"base": base, "lora": lora, "steps": steps, "alpha": alpha, "inject_frac": inject_frac,
            "code": code_digest(*parts), "libraries": versions(*libraries), **extra}


def editor_identity(context: SourceContext, steps: int) -> dict:
    from gift_core.editor.pipeline import LORA_WEIGHT_NAME

    p = context.editor
    return _identity(EDITOR_CODE, model_id(context.base), file_sha256(Path(context.lora_dir) / LORA_WEIGHT_NAME),
                     steps, p.alpha, p.inject_frac, resolution=p.resolution, guidance_scale=p.guidance_scale,
                     dtype=p.dtype)


class EditorSource(GoalSource):
    def __init__(self, context: SourceContext, steps: int):
        from gift_core.editor.pipeline import GoalEditor, load_pipeline

        p = context.editor
        if context.lora_dir is None:
            raise ValueError("the editor sources need a trained LoRA folder (context.lora_dir)")
        pipe = load_pipeline(context.base, p.dtype, context.lora_dir, p.cpu_offload, context.device)
        self.editor = GoalEditor(pipe, p.resolution, steps, p.alpha, p.inject_frac, p.guidance_scale)
        self._identity = editor_identity(context, steps)   # after loading: a hub base's revision is now cached

    def identity(self) -> dict:
        return self._identity

    def generate(self, requests: list[GoalRequest]) -> list[np.ndarray]:
        return self.editor.generate([r.observation for r in requests], [r.instruction for r in requests],
                                    [r.seed for r in requests])


@register("ours")
def ours(context: SourceContext) -> GoalSource:
    return EditorSource(context, context.editor.steps)


def filtered_identity(editor: dict, candidates: int, scorer_digest: str) -> dict:
    """ours' identity plus what picks among the candidates: K, the scorer's digest and the filter's code."""
    return {**editor, "candidates": candidates, "scorer": scorer_digest, "filter_code": code_digest("editor/filter.py")}


@register("ours_filtered")
class FilteredSource(GoalSource):
    def __init__(self, context: SourceContext):
        from gift_core.editor.filter import load_scorer

        if context.scorer_dir is None:
            raise ValueError("the ours_filtered source needs a trained goal scorer folder (context.scorer_dir)")
        if context.candidates < 2:
            raise ValueError(f"ours_filtered needs at least 2 candidates, got {context.candidates}")
        self.scorer, digest = load_scorer(context.scorer_dir)
        self.editor_source = EditorSource(context, context.editor.steps)
        self.candidates = context.candidates
        self.batch_size = max(1, EditorSource.batch_size // self.candidates)
        self._identity = filtered_identity(self.editor_source.identity(), self.candidates, digest)

    def identity(self) -> dict:
        return self._identity

    def generate(self, requests: list[GoalRequest]) -> list[np.ndarray]:
        from gift_core.editor.filter import best_candidates, candidate_seeds, score_candidates

        k = self.candidates
        expanded = [GoalRequest(r.spec, r.observation, r.instruction, s, r.gt_goal)
                    for r in requests for s in candidate_seeds(r.seed, k)]
        candidates = np.stack(self.editor_source.generate(expanded)).reshape(len(requests), k, *requests[0].observation.shape)
        observations = np.stack([r.observation for r in requests])
        scores = score_candidates(self.scorer, observations, candidates, [r.instruction for r in requests])
        return best_candidates(candidates, scores)


@register("turbo")
def turbo(context: SourceContext) -> GoalSource:
    return EditorSource(context, context.editor.turbo_steps)


@register("susie")
class SusieSource(GoalSource):
    def __init__(self, context: SourceContext):
        from gift_core.editor.susie import SusieEditor

        p = context.editor
        if context.susie_dir is None:
            raise ValueError("the susie source needs a trained editor folder (context.susie_dir)")
        self.editor = SusieEditor(context.susie_dir, p.resolution, p.steps, p.susie.guidance_scale,
                                  p.susie.image_guidance_scale)
        self._identity = _identity(EDITOR_CODE, model_id(context.susie_dir), None, p.steps, resolution=p.resolution,
                                   guidance_scale=p.susie.guidance_scale,
                                   image_guidance_scale=p.susie.image_guidance_scale)

    def identity(self) -> dict:
        return self._identity

    def generate(self, requests: list[GoalRequest]) -> list[np.ndarray]:
        return self.editor.generate([r.observation for r in requests], [r.instruction for r in requests],
                                    [r.seed for r in requests])


def gt_goals(requests: list[GoalRequest]) -> list[np.ndarray]:
    """The known GT goal of each request, else the expert's terminal frame from its spec."""
    todo = [r for r in requests if r.gt_goal is None]
    rolled = iter(expert_goal_images([r.spec for r in todo], image_size=todo[0].observation.shape[0]) if todo else [])
    return [r.gt_goal if r.gt_goal is not None else next(rolled) for r in requests]


@register("gt")
class GTSource(GoalSource):
    def __init__(self, context: SourceContext):
        pass

    def identity(self) -> dict:
        return _identity(SIM_CODE)

    def generate(self, requests: list[GoalRequest]) -> list[np.ndarray]:
        return gt_goals(requests)


def blur_noise(image: np.ndarray, seed: int) -> np.ndarray:
    radius = image.shape[0] * BLUR_RADIUS_FRACTION
    blurred = np.asarray(Image.fromarray(image).filter(ImageFilter.GaussianBlur(radius)), dtype=np.float32)
    noise = np.random.default_rng(seed).normal(0.0, NOISE_STD, image.shape)
    return np.clip(blurred + noise, 0, 255).round().astype(np.uint8)


def other_task_goals(requests: list[GoalRequest]) -> list[np.ndarray]:
    """GT goal of the same benchmark, setting and seed in another task family (picked by the item seed)."""
    specs = []
    for request in requests:
        spec = request.spec
        others = [t for t in get_benchmark(spec.benchmark).task_names() if t != spec.task]
        if not others:
            raise ValueError(f"benchmark {spec.benchmark!r} has no task other than {spec.task!r}")
        specs.append(dataclasses.replace(spec, task=others[np.random.default_rng(request.seed).integers(len(others))]))
    return expert_goal_images(specs, image_size=requests[0].observation.shape[0])


DEGRADED_MODES = ("blur_noise", "other_task")


@register("degraded")
class DegradedSource(GoalSource):
    def __init__(self, context: SourceContext):
        if context.degraded not in DEGRADED_MODES:
            raise ValueError(f"unknown degraded mode {context.degraded!r}; valid: {list(DEGRADED_MODES)}")
        self.mode = context.degraded

    def identity(self) -> dict:
        return _identity(DEGRADED_CODE, mode=self.mode, blur=BLUR_RADIUS_FRACTION, noise=NOISE_STD)

    def generate(self, requests: list[GoalRequest]) -> list[np.ndarray]:
        if self.mode == "other_task":
            return other_task_goals(requests)
        return [blur_noise(goal, r.seed) for goal, r in zip(gt_goals(requests), requests)]
