"""Stages pretrain@backbone and finetune@backbone-variant over gift_core.train."""

from __future__ import annotations

import mlflow
from prefect import task

from gift_core import paths, train
from gift_core.atomic import write_file
from gift_core.config import Params
from gift_core.features import load_features
from gift_core.data.split import read_manifest
from gift_core.policies import LEROBOT_BACKBONES, load_policy
from tasks.features import train_episodes
from tasks.tracking import stage_run, write_metrics


def _write_loss_curve(path, losses: list[float], every: int = 1) -> None:
    rows = "".join(f"{step},{loss:.6f}\n" for step, loss in enumerate(losses) if step % every == 0)
    write_file(path, "step,loss\n" + rows)


def _log_losses(losses: list[float]) -> None:
    stride = max(1, len(losses) // 200)
    for step in range(0, len(losses), stride):
        mlflow.log_metric("loss", losses[step], step=step)


def _log_precision(result: train.TrainResult) -> str:
    """The precision the run trained in (`auto` resolved on this machine): an MLflow param, and returned for
    the stage's metrics file, so outputs that depend on the CPU say so."""
    mlflow.log_param("precision_used", result.precision)
    return result.precision


def _train_split(benchmark: str) -> list[int]:
    return read_manifest(paths.split_dir(benchmark))["train"]


@task(name="pretrain")
def pretrain(params: Params, backbone: str, benchmark: str) -> dict:
    budget = params.pretrain_of(benchmark)
    with stage_run(params, "pretrain", f"pretrain-{backbone}-{benchmark}",
                   tags={"backbone": backbone, "benchmark": benchmark},
                   log_params={"pretrain": budget.model_dump()}):
        out = paths.policy_dir(benchmark, backbone, "base")
        if backbone in LEROBOT_BACKBONES:   # images through lerobot's dataset
            result = train.pretrain_lerobot(backbone, params.init_of(backbone), paths.dataset_dir(benchmark),
                                            _train_split(benchmark), budget, out, seed=params.seed)
        else:
            episodes = train_episodes(benchmark, images=False)   # features are cached
            result = train.pretrain(backbone, episodes, load_features(paths.features_dir(benchmark)),
                                    budget, out, seed=params.seed)
        _log_losses(result.losses)
        _write_loss_curve(paths.METRICS / "pretrain" / f"{benchmark}-{backbone}-loss.csv", result.losses)
        policy = load_policy(out)
        metrics = {"steps": result.steps, "final_loss": result.losses[-1] if result.losses else None,
                   "seconds": result.seconds, "params": sum(p.numel() for p in policy.parameters()),
                   "precision": _log_precision(result)}
        write_metrics(paths.metrics_path("pretrain", f"{benchmark}-{backbone}"), metrics)
        return metrics


@task(name="finetune")
def finetune(params: Params, backbone: str, variant: str, benchmark: str, training_seed: int | None = None) -> dict:
    """Fine-tune `variant` from the base; `training_seed`: one of params' extra_training_seeds, a further
    training run (`gift-seed1`, paths.trained_variant) beside the main matrix's at params `seed`."""
    if variant not in params.variants:
        raise ValueError(f"unknown variant {variant!r}; defined: {sorted(params.variants)}")
    seed = params.training_seed_of(training_seed)
    budget = params.finetune_of(benchmark)
    spec = params.variants[variant]
    run = paths.trained_variant(variant, training_seed)
    with stage_run(params, "finetune", f"finetune-{backbone}-{run}-{benchmark}",
                   tags={"backbone": backbone, "variant": variant, "benchmark": benchmark, "training_seed": str(seed)},
                   log_params={"finetune": budget.model_dump(), "variant": spec.model_dump()}):
        base_dir, out = paths.policy_dir(benchmark, backbone, "base"), paths.policy_dir(benchmark, backbone, run)
        if backbone in LEROBOT_BACKBONES:
            lora = budget.lora.get(backbone)
            result = train.finetune_lerobot(base_dir, spec, paths.dataset_dir(benchmark), _train_split(benchmark),
                                            budget, out, seed=seed, lora=lora.gift_fields() if lora else None)
        else:
            episodes = train_episodes(benchmark, images=False)   # features are cached
            result = train.finetune(base_dir, spec, episodes, load_features(paths.features_dir(benchmark)),
                                    budget, out, seed=seed)
        _log_losses(result.losses)
        _write_loss_curve(paths.METRICS / "finetune" / f"{benchmark}-{backbone}-{run}-loss.csv", result.losses)
        base, tuned = load_policy(base_dir), load_policy(out)
        params_base = sum(p.numel() for p in base.parameters())
        params_total = sum(p.numel() for p in tuned.parameters())
        trainable = sum(p.numel() for group in tuned.gift_parameter_groups().values() for p in group)
        metrics = {"steps": result.steps, "final_loss": result.losses[-1] if result.losses else None,
                   "seconds": result.seconds, "precision": _log_precision(result), "params_base": params_base,
                   "params_extra": params_total - params_base,
                   "params_trainable": trainable, "training_seed": seed}
        write_metrics(paths.metrics_path("finetune", f"{benchmark}-{backbone}-{run}"), metrics)
        return metrics
