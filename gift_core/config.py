"""Typed, validated params. A misspelled key or an impossible value fails on load, naming the key.

`load_params()` reads params.yaml, deep-merges an optional profile overlay (profiles/<name>.yaml,
selected by argument or $GIFT_PROFILE) and validates the result into `Params`.
"""

from __future__ import annotations

import copy
import hashlib
import importlib
import json
import os
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

REPO_ROOT = Path(__file__).resolve().parent.parent

# Each vocabulary comes from its registry, imported when a value is first validated (no import cycle;
# gift_core.policies and gift_core.injection import torch, the others stay light).
REGISTRIES = {
    "setting": ("gift_core.sim.base", "SETTINGS"),
    "goal source": ("gift_core.editor.sources", "SOURCES"),
    "degraded mode": ("gift_core.editor.sources", "DEGRADED_MODES"),
    "injection": ("gift_core.injection", "INJECTIONS"),
    "backbone": ("gift_core.policies", "BACKBONES"),
    "mini family": ("gift_core.policies", "MINI_FAMILIES"),
    "tabletop task family": ("gift_core.sim.tabletop.tasks", "FAMILIES"),
}


def registered_names(kind: str):
    module, name = REGISTRIES[kind]
    return getattr(importlib.import_module(module), name)


def check_registered(kind: str, names) -> None:
    valid = registered_names(kind)
    unknown = [n for n in ([names] if isinstance(names, str) else names) if n not in valid]
    if unknown:
        raise ValueError(f"unknown {kind}(s) {unknown}; registered: {sorted(valid)}")


def registered(kind: str):
    """A str that must be a name of the `kind` registry."""
    def check(value: str) -> str:
        check_registered(kind, value)
        return value
    return Annotated[str, AfterValidator(check)]


Setting = registered("setting")


def setting_initials(setting: str) -> str:
    """The short name of a setting in tables and metric names: visual_matching -> VM."""
    return "".join(word[0] for word in setting.split("_")).upper()
GoalSource = registered("goal source")


class ConfigError(ValueError):
    """A params file that does not validate. The message names every offending key."""


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class DatasetParams(Section):
    """Shared by every benchmark's demonstrations."""

    setting: Setting = "visual_matching"
    image_size: int = Field(ge=32, le=512)
    wrist_camera: bool = False
    seed: int = Field(ge=0)
    train_fraction: float = Field(gt=0.0, lt=1.0)


class BudgetOverride(Section):
    """A benchmark's own training budget: these keys replace the pretrain or finetune section's for it."""

    epochs: int | None = Field(default=None, ge=1)
    steps: int | None = Field(default=None, ge=1)
    batch_size: int | None = Field(default=None, ge=1)
    lr: float | None = Field(default=None, gt=0.0, lt=1.0)

    def applied_to(self, section):
        return section.model_copy(update=self.model_dump(exclude_none=True))


class DemoParams(Section):
    """How a benchmark's demonstrations are recorded: stage make_dataset's params, apart from its budgets, so a
    budget change does not record the demos again."""

    episodes_per_task: int = Field(ge=2)
    # recorded on top of episodes_per_task and held out (the goal-information set, gift_core.goal_info);
    # 0: the split holds out the 1 - dataset.train_fraction share of episodes_per_task instead
    held_out_per_task: int = Field(default=0, ge=0)
    # share of the demos recorded in each setting (default: all in dataset.setting)
    settings: dict[Setting, float] | None = None

    @field_validator("settings")
    @classmethod
    def _shares(cls, shares: dict | None) -> dict | None:
        if shares is not None and (not shares or min(shares.values()) <= 0 or abs(sum(shares.values()) - 1) > 1e-6):
            raise ValueError(f"shares must be positive and sum to 1, got {shares}")
        return shares


MOVED_TO_DEMOS = {"episodes_per_task": "episodes_per_task", "held_out_per_task": "held_out_per_task",
                  "demo_settings": "settings"}   # keys of a benchmark before its demos section


class BenchmarkParams(Section):
    """One benchmark of the matrix: the task families it records demos of and evaluates."""

    task_families: list[str] = Field(min_length=1)
    demos: DemoParams
    settings: list[Setting] = Field(min_length=1)   # the settings it is evaluated in
    # this benchmark's recipe where it differs from the pretrain / finetune sections (GIFT and its no-goal
    # twin share it, so they get the same budget); {}: the section's. Written out, as DVC tracks each key alone
    pretrain: BudgetOverride
    finetune: BudgetOverride

    @model_validator(mode="before")
    @classmethod
    def _keys_dvc_tracks(cls, raw):
        if not isinstance(raw, dict):
            return raw
        if moved := [key for key in MOVED_TO_DEMOS if key in raw]:
            raise ValueError("now under the benchmark's demos section: " + ", ".join(
                f"{key} -> demos.{MOVED_TO_DEMOS[key]}" for key in moved))
        if missing := [key for key in ("pretrain", "finetune") if key not in raw]:
            raise ValueError(f"missing {' and '.join(missing)}: write "
                             + ", ".join(f"`{key}: {{}}`" for key in missing)
                             + " to train with the section's recipe (the stages' DVC params name these keys)")
        return raw


class TrainParams(Section):
    epochs: int = Field(ge=1)
    batch_size: int = Field(ge=1)
    lr: float = Field(gt=0.0, lt=1.0)
    checkpoint_every: int = Field(default=200, ge=1)   # optimiser steps between resumable checkpoints
    steps: int | None = Field(default=None, ge=1)       # optimiser steps; when set, the budget instead of epochs
    # mini families: bfloat16 autocast (float32 weights), or auto: bfloat16 where the CPU has native bf16
    # (gift_core/hardware.py); lerobot backbones train in float32
    precision: Literal["float32", "bfloat16", "auto"] = "float32"


class GiftLoraParams(Section):
    """peft LoRA in a lerobot backbone's GIFT fine-tune (the plugin's lora_* config fields)."""
    rank: int = Field(ge=1)
    alpha: float = Field(gt=0.0)
    home: Literal["vlm", "action_expert"] = "action_expert"   # lerobot_policy_gift.gift.LORA_HOMES
    targets: list[str] = Field(min_length=1)                 # module names LoRA wraps, e.g. q_proj

    def gift_fields(self) -> dict:
        return {"lora_rank": self.rank, "lora_alpha": self.alpha, "lora_home": self.home,
                "lora_targets": list(self.targets)}


class FinetuneParams(TrainParams):
    variants: list[str] = Field(min_length=1)
    lora: dict[str, GiftLoraParams] = {}   # lerobot backbone -> LoRA of its GIFT fine-tunes (absent: none)


class VariantParams(Section):
    goal: bool = True
    semantic_contrast: bool = True
    injection: registered("injection") = "zeroconv"
    use_language: bool = True


class EditorPretrainParams(Section):
    vae_steps: int = Field(ge=1)
    transformer_steps: int = Field(ge=1)
    batch_size: int = Field(ge=1)
    lr: float = Field(gt=0.0, lt=1.0)


class LoraParams(Section):
    rank: int = Field(ge=1)
    alpha: float = Field(gt=0.0)
    init: Literal["gaussian", "default"] = "gaussian"
    epochs: int = Field(ge=1)
    batch_size: int = Field(ge=1)        # per device
    effective_batch: int = Field(ge=1)   # per optimizer step over every device, reached by accumulation
    lr: float = Field(gt=0.0, lt=1.0)
    text_dropout: float = Field(ge=0.0, le=1.0)
    image_dropout: float = Field(ge=0.0, le=1.0)

    @model_validator(mode="after")
    def _effective_batch_divides(self) -> "LoraParams":
        self.accumulation(1)
        return self

    def accumulation(self, world_size: int) -> int:
        """Micro-batches per optimizer step: effective_batch / (batch_size x world_size), which must divide."""
        per_pass = self.batch_size * world_size
        if self.effective_batch % per_pass:
            raise ValueError(f"effective_batch {self.effective_batch} is not a multiple of batch_size "
                             f"{self.batch_size} x {world_size} device(s)")
        return self.effective_batch // per_pass


class SusieParams(Section):
    """The IP2P-style `susie` goal source (gift_core/editor/susie.py)."""

    train_steps: int = Field(ge=1)
    batch_size: int = Field(ge=1)
    lr: float = Field(gt=0.0, lt=1.0)
    text_dropout: float = Field(ge=0.0, le=1.0)
    image_dropout: float = Field(ge=0.0, le=1.0)
    guidance_scale: float = Field(ge=0.0)
    image_guidance_scale: float = Field(ge=0.0)


class EditorParams(Section):
    base: str = "embedded"
    resolution: int = Field(ge=16, le=1024)
    steps: int = Field(ge=1)
    turbo_steps: int = Field(ge=1)
    alpha: float = Field(ge=0.0, le=1.0)
    inject_frac: float = Field(ge=0.0, le=1.0)
    guidance_scale: float = Field(ge=0.0)
    dtype: Literal["float32", "bfloat16", "float16"] = "float32"
    gradient_checkpointing: bool = False
    cpu_offload: bool = False
    pretrain: EditorPretrainParams
    lora: LoraParams
    susie: SusieParams
    # benchmarks whose triples the editor (and the goal scorer) do not train on: those whose instructions do not
    # name the target, as an instruction-only editor cannot learn their goals. A name not in the matrix is ignored.
    excluded_benchmarks: list[str] = []

    @field_validator("resolution")
    @classmethod
    def _multiple_of_16(cls, value: int) -> int:
        if value % 16:
            raise ValueError("must be a multiple of 16 (VAE factor 8 times the 2x2 patch)")
        return value


class GoalFilterParams(Section):
    """ours_filtered: candidates per goal, and the goal scorer's training (gift_core/editor/filter.py)."""

    candidates: int = Field(4, ge=2)
    hidden: int = Field(64, ge=1)
    steps: int = Field(300, ge=1)
    lr: float = Field(1e-3, gt=0.0, lt=1.0)


class GoalParams(Section):
    seed: int = Field(ge=0)
    sources: list[GoalSource] = Field(min_length=1)
    seed_source: GoalSource = "ours"
    extra_seeds: list[int] = []
    degraded: registered("degraded mode") = "blur_noise"
    filter: GoalFilterParams = GoalFilterParams()


class EvaluateParams(Section):
    benchmarks: list[str] = Field(min_length=1)
    trials_per_task: int = Field(ge=1)
    seed_offset: int = Field(ge=0)
    validation_seed_offset: int = Field(default=200000, ge=0)   # the seeds recipes are chosen on (`--seeds validation`)
    workers: int = Field(ge=1)
    envs_per_worker: int = Field(8, ge=1)   # episodes each worker steps in lockstep (speed only)
    policies: list[str] = Field(min_length=1)
    goal_source: GoalSource = "ours"
    extra_goal_sources: list[GoalSource] = []   # GIFT also evaluated with these goals on the full matrix

    @model_validator(mode="before")
    @classmethod
    def _moved_settings(cls, raw):
        if isinstance(raw, dict) and "settings" in raw:
            raise ValueError("settings: now each benchmark's own (benchmarks.<name>.settings), which its "
                             "evaluations track alone")
        return raw


class TableScope(Section):
    """The one backbone, benchmark and setting a family of ablation tables runs on."""
    benchmark: str
    backbone: str
    setting: Setting = "visual_matching"


class AblationParams(TableScope):
    """The injection and modality ablations: extra fine-tuned variants; and the GIFT policy there fed goals from
    sources that need no instruction-only editor (gt vs degraded where only the goal image names the target)."""
    variants: list[str]
    goal_sources: list[GoalSource] = []


class GoalQualityParams(TableScope):
    """The goal-quality, edit-quality and editing-seed tables (and the videos): the GIFT policy fed goals from
    other sources. Apart from `ablations`, since the editor's goals are measured where the editor trains, and the
    injection where the policy reads its goal."""
    sources: list[GoalSource]


class TrackingParams(Section):
    uri: str = "sqlite:///mlflow/mlflow.db"
    experiment: str = "gift"


class OrchestrationParams(Section):
    task_runner: Literal["thread", "dask", "ray"] = "thread"
    retries: int = Field(ge=0, le=10)


class VideoParams(Section):
    """Rollout videos (stage videos): base vs GIFT side by side on the goal-quality backbone and benchmark."""
    episodes_per_task: int = Field(1, ge=1, le=8)   # the first K evaluation seeds of every task
    fps: int = Field(10, ge=1, le=60)
    # tasks that also get one video per other goal source next to the main one (where the goal-quality
    # benchmark has them; a name no benchmark knows fails)
    goal_source_tasks: list[str] = []


class Params(Section):
    profile: str
    seed: int = Field(ge=0)
    # more training runs of GIFT and its twin: fine-tuned again from the same base at these seeds (batch order,
    # noise, injector init), evaluated with evaluate.goal_source's goals; the report pools them with run 0
    extra_training_seeds: list[int] = []
    dataset: DatasetParams
    benchmarks: dict[str, BenchmarkParams] = Field(min_length=1)
    backbones: list[str] = Field(min_length=1)
    # starting weights per backbone: "scratch" (the default), a hub id or a local folder (lerobot backbones)
    backbone_init: dict[str, str] = {}
    pretrain: TrainParams
    finetune: FinetuneParams
    variants: dict[str, VariantParams]
    editor: EditorParams
    goals: GoalParams
    evaluate: EvaluateParams
    ablations: AblationParams
    goal_quality: GoalQualityParams
    tracking: TrackingParams
    orchestration: OrchestrationParams
    videos: VideoParams = VideoParams()

    @model_validator(mode="after")
    def _cross_references(self) -> "Params":
        from gift_core.sim.registry import BENCHMARKS  # names only; no simulator is imported

        unknown = [b for b in self.benchmarks if b not in BENCHMARKS]
        if unknown:
            raise ValueError(f"benchmarks: unknown benchmark(s) {unknown}; valid: {sorted(BENCHMARKS)}")
        for name, spec in self.benchmarks.items():   # benchmarks whose task names load without a simulator
            if f"{name} task family" in REGISTRIES:
                try:
                    check_registered(f"{name} task family", spec.task_families)
                except ValueError as error:
                    raise ValueError(f"benchmarks.{name}.task_families: {error}") from None
        unknown = [b for b in self.editor.excluded_benchmarks if b not in BENCHMARKS]
        if unknown:
            raise ValueError(f"editor.excluded_benchmarks: unknown benchmark(s) {unknown}; valid: {sorted(BENCHMARKS)}")
        if all(b in self.editor.excluded_benchmarks for b in self.benchmarks):
            raise ValueError("editor.excluded_benchmarks: excludes every benchmark, so the goal editor has no triples")
        try:
            check_registered("backbone", list(self.backbones))
        except ValueError as error:
            raise ValueError(f"backbones: {error}") from None
        missing = [b for b in self.evaluate.benchmarks if b not in self.benchmarks]
        if missing:
            raise ValueError(f"evaluate.benchmarks: {missing} not defined under benchmarks ({sorted(self.benchmarks)})")
        for key, section in (("ablations", self.ablations), ("goal_quality", self.goal_quality)):
            # the tables' base and GIFT rows come from the main results there
            if section.benchmark not in self.evaluate.benchmarks:
                raise ValueError(f"{key}.benchmark: {section.benchmark!r} is not in evaluate.benchmarks "
                                 f"{self.evaluate.benchmarks}")
            if section.setting not in self.settings_of(section.benchmark):
                raise ValueError(f"{key}.setting: {section.setting!r} is not a setting {section.benchmark!r} is "
                                 f"evaluated in ({self.settings_of(section.benchmark)})")
            if section.backbone not in self.backbones:
                raise ValueError(f"{key}.backbone: {section.backbone!r} is not in backbones {self.backbones}")
        policies = {"base", *self.variants}
        for key, names, known in (
            ("finetune.variants", self.finetune.variants, self.variants),
            ("ablations.variants", self.ablations.variants, self.variants),
            ("evaluate.policies", self.evaluate.policies, policies),
        ):
            unknown = [n for n in names if n not in known]
            if unknown:
                raise ValueError(f"{key}: unknown variant(s) {unknown}; defined: {sorted(known)}")
        # each goal source is evaluated once per scope: a later list may not repeat an earlier one
        ab, quality, extra = self.ablations, self.goal_quality, self.evaluate.extra_goal_sources
        same_scope = (ab.benchmark, ab.backbone, ab.setting) == (quality.benchmark, quality.backbone, quality.setting)
        main = {"evaluate.goal_source": [self.evaluate.goal_source]}
        for key, sources, earlier in (
                ("goal_quality.sources", quality.sources, main),
                ("evaluate.extra_goal_sources", extra, {**main, "goal_quality.sources": quality.sources}),
                ("ablations.goal_sources", ab.goal_sources, {**main, "evaluate.extra_goal_sources": extra, **(
                    {"goal_quality.sources on the same benchmark, backbone and setting": quality.sources}
                    if same_scope else {})})):
            clash = [s for s in sources if any(s in names for names in earlier.values())]
            if clash:
                raise ValueError(f"{key}: {clash} already evaluated ({' or '.join(earlier)}); drop it from {key}, "
                                 "or it is evaluated twice")
        used = [self.evaluate.goal_source, *extra, *quality.sources, *ab.goal_sources]
        if self.goals.extra_seeds:
            used.append(self.goals.seed_source)
        missing = list(dict.fromkeys(s for s in used if s not in self.goals.sources))
        if missing:
            raise ValueError(f"goals.sources: {missing} are evaluated but not generated")
        for backbone in self.finetune.lora:
            if backbone not in self.backbones or backbone in registered_names("mini family"):
                raise ValueError(f"finetune.lora: {backbone!r} is not a lerobot backbone of backbones {self.backbones}")
        for backbone, init in self.backbone_init.items():
            if backbone not in self.backbones:
                raise ValueError(f"backbone_init: {backbone!r} is not in backbones {self.backbones}")
            if backbone in registered_names("mini family") and init != "scratch":
                raise ValueError(f"backbone_init.{backbone}: the mini families start from scratch, got {init!r}")
        training = self.extra_training_seeds
        if self.seed in training or len(set(training)) != len(training) or min(training, default=0) < 0:
            raise ValueError(f"extra_training_seeds: {training} must be distinct seeds >= 0 other than seed "
                             f"({self.seed}), whose training run the main matrix already is")
        missing = [v for v in ("gift", "baseline") if v not in self.finetune.variants or v not in self.evaluate.policies]
        if training and missing:
            raise ValueError(f"extra_training_seeds: the training runs compare gift with baseline; add {missing} to "
                             "finetune.variants and evaluate.policies")
        evaluation, validation = self.evaluate.seed_offset, self.evaluate.validation_seed_offset
        if abs(evaluation - validation) < self.evaluate.trials_per_task:
            raise ValueError(f"evaluate.validation_seed_offset: seeds {validation}.. overlap the evaluation seeds "
                             f"{evaluation}..{evaluation + self.evaluate.trials_per_task - 1}")
        if self.editor.turbo_steps > self.editor.steps:
            raise ValueError("editor.turbo_steps: must not exceed editor.steps")
        # a name any benchmark knows (a typo fails); those not in the goal-quality benchmark are not filmed
        known = {t for spec in self.benchmarks.values() for t in spec.task_families}
        known |= {t for kind in REGISTRIES if kind.endswith(" task family") for t in registered_names(kind)}
        unknown = [t for t in self.videos.goal_source_tasks if t not in known]
        if unknown:
            raise ValueError(f"videos.goal_source_tasks: unknown task(s) {unknown}; known: {sorted(known)}")
        return self

    def training_seed_of(self, training_seed: int | None) -> int:
        """The seed a training run fine-tunes at: `seed` for the main matrix's (None), else one of
        extra_training_seeds (any other fails, naming them)."""
        if training_seed is None:
            return self.seed
        if training_seed not in self.extra_training_seeds:
            raise ValueError(f"training seed {training_seed} is not in extra_training_seeds "
                             f"{self.extra_training_seeds} (the main run's seed {self.seed} needs none)")
        return training_seed

    def init_of(self, backbone: str) -> str:
        """Where `backbone`'s weights start: "scratch", a hub id or a local folder."""
        return self.backbone_init.get(backbone, "scratch")

    def settings_of(self, benchmark: str) -> list[str]:
        """The settings `benchmark` is evaluated in (benchmarks.<name>.settings)."""
        return benchmark_spec(self, benchmark).settings

    def demo_settings_of(self, benchmark: str) -> dict[str, float]:
        """The share of `benchmark`'s demos recorded in each setting: its `demos.settings`, else dataset.setting."""
        return benchmark_spec(self, benchmark).demos.settings or {self.dataset.setting: 1.0}

    def pretrain_of(self, benchmark: str) -> TrainParams:
        """The pretrain section with `benchmark`'s own budget keys applied."""
        return benchmark_spec(self, benchmark).pretrain.applied_to(self.pretrain)

    def finetune_of(self, benchmark: str) -> FinetuneParams:
        """The finetune section with `benchmark`'s own budget keys applied."""
        return benchmark_spec(self, benchmark).finetune.applied_to(self.finetune)

    def goal_scopes(self, source: str, seed: int) -> list[tuple[str, list[str]]]:
        """The (benchmark, settings) whose evaluation episodes read `source`'s goals at `seed`: every benchmark
        and setting for the main results' sources; else the goal-quality scope, and the ablation scope for
        ablations.goal_sources."""
        if source in (self.evaluate.goal_source, *self.evaluate.extra_goal_sources) and seed == self.goals.seed:
            return [(b, self.settings_of(b)) for b in self.evaluate.benchmarks]
        quality, ablation = self.goal_quality, self.ablations
        scopes = [(quality.benchmark, [quality.setting])]
        if (source in ablation.goal_sources and seed == self.goals.seed
                and (ablation.benchmark, ablation.setting) != (quality.benchmark, quality.setting)):
            scopes.append((ablation.benchmark, [ablation.setting]))
        return scopes

    def seed_offset_of(self, seeds: str) -> int:
        """First seed of the `evaluation` (test) or `validation` range."""
        offsets = {"evaluation": self.evaluate.seed_offset, "validation": self.evaluate.validation_seed_offset}
        if seeds not in offsets:
            raise ValueError(f"unknown seed range {seeds!r}; valid: {sorted(offsets)}")
        return offsets[seeds]

    def hash(self) -> str:
        """Stable hash of the validated params (tagged on every MLflow run)."""
        blob = json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def benchmark_spec(params: Params, benchmark: str) -> BenchmarkParams:
    if benchmark not in params.benchmarks:
        raise ValueError(f"benchmark {benchmark!r} is not defined under benchmarks ({sorted(params.benchmarks)})")
    return params.benchmarks[benchmark]


# A profile's value for these keys replaces the base's mapping instead of merging into it,
# so a profile can drop a benchmark as well as add one.
REPLACED_BY_PROFILES = frozenset({"benchmarks"})


def deep_merge(base: dict, overlay: dict) -> dict:
    merged = copy.deepcopy(base)
    for key, value in overlay.items():
        if key in REPLACED_BY_PROFILES:
            merged[key] = copy.deepcopy(value)
        elif isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def _format_errors(error: ValidationError, source: str) -> str:
    lines = [f"invalid params in {source}:"]
    for item in error.errors():
        key = ".".join(str(p) for p in item["loc"]) or "<root>"
        message = item["msg"]
        if item["type"] == "extra_forbidden":
            message = "unknown key (misspelled?)"
        elif item["type"] == "missing":
            message = "required key is missing"
        lines.append(f"  {key}: {message}")
    return "\n".join(lines)


def validate_params(raw: dict, source: str = "<dict>") -> Params:
    try:
        return Params.model_validate(raw)
    except ValidationError as error:
        raise ConfigError(_format_errors(error, source)) from None


def read_yaml(path: Path) -> dict:
    if not path.exists():
        raise ConfigError(f"params file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as error:
        raise ConfigError(f"{path} is not valid YAML: {error}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping")
    return data


def profile_path(name: str, root: Path = REPO_ROOT) -> Path:
    path = root / "profiles" / f"{name}.yaml"
    if not path.exists():
        known = sorted(p.stem for p in (root / "profiles").glob("*.yaml"))
        raise ConfigError(f"unknown profile {name!r}; known profiles: {known}")
    return path


def selected_profile(profile: str | None) -> str | None:
    """The profile named, else $GIFT_PROFILE's, else none."""
    return profile if profile is not None else os.environ.get("GIFT_PROFILE") or None


def load_params(path: str | Path | None = None, profile: str | None = None) -> Params:
    """Load params.yaml (default: the repo's), overlaid with a profile if one is named."""
    path = Path(path) if path else Path.cwd() / "params.yaml"
    raw = read_yaml(path)
    profile = selected_profile(profile)
    source = str(path)
    if profile:
        raw = deep_merge(raw, read_yaml(profile_path(profile, path.parent)))
        source = f"{path} + profiles/{profile}.yaml"
    return validate_params(raw, source)


def require_applied(profile: str | None, path: str | Path | None = None) -> None:
    """A pipeline's stages run under DVC, which reads params.yaml: a profile (named, or $GIFT_PROFILE's) reaches
    them only once merged into it (`gift use-profile`). Refuse one that is not: the run would get the default
    params under the profile's name."""
    profile = selected_profile(profile)
    if not profile:
        return
    path = Path(path) if path else Path.cwd() / "params.yaml"
    raw = read_yaml(path)
    if deep_merge(raw, read_yaml(profile_path(profile, path.parent))) != raw:
        raise ConfigError(f"profile {profile!r} is not merged into {path}, and DVC runs the stages with that file: "
                          f"run `gift use-profile {profile}` (or `make pipeline PROFILE={profile}`) first, in a "
                          f"clone of its own, as the profile shares the default's output paths")
