"""Stage evaluate@backbone-policy-benchmark: closed-loop rollouts of one policy in every setting.

The episodes fan out as mapped Prefect tasks (one shard per worker); each shard drives its own spawned
rollout process, so the task runner (params orchestration.task_runner) only schedules. A Dask or Ray
runner is a params switch.
"""

from __future__ import annotations

import time
from pathlib import Path

import mlflow
import pandas as pd
from prefect import flow, task, unmapped
from prefect.cache_policies import NO_CACHE

from gift_core import evaluate as rollouts
from gift_core import paths
from gift_core.config import Params, benchmark_spec, setting_initials
from gift_core.goals import load_goals
from tasks.runners import task_runner
from tasks.tracking import stage_run, write_metrics


@task(name="rollout-shard", task_run_name="rollouts {shard_index}", retries=1, retry_delay_seconds=2,
      cache_policy=NO_CACHE)
def rollout_shard(policy_dir: str, specs: list, goals: dict | None, image_size: int, envs_per_worker: int,
                  shard_index: int) -> dict:
    return rollouts.evaluate(policy_dir, specs, goals, workers=1, image_size=image_size, progress=True,
                             envs_per_worker=envs_per_worker)


def shard(items: list, count: int) -> list[list]:
    return [items[i::count] for i in range(count) if items[i::count]]


def evaluation_name(backbone: str, variant: str, benchmark: str, source: str, seed: int) -> str:
    return f"{backbone}-{variant}-{benchmark}-{source}-{seed}"


def run_rollouts(params: Params, policy_dir: str, specs: list, goals: dict | None) -> dict:
    """Fan the episodes out over mapped tasks inside a flow run, then merge the shards."""
    workers = min(params.evaluate.workers, len(specs))

    @flow(name="evaluate-rollouts", flow_run_name=f"rollouts {Path(policy_dir).name} ({len(specs)} episodes)",
          task_runner=task_runner(params.orchestration.task_runner, workers))
    def evaluate_rollouts() -> list[dict]:
        shards = shard(specs, workers)
        futures = rollout_shard.map(unmapped(policy_dir), shards, unmapped(goals),
                                    unmapped(params.dataset.image_size), unmapped(params.evaluate.envs_per_worker),
                                    list(range(len(shards))))
        return [f.result() for f in futures]

    records = [r for part in evaluate_rollouts() for r in part["records"]]
    return {"records": sorted(records, key=lambda r: (r["setting"], r["task"], r["seed"]))}


def goal_index(source: str, seed: int, seeds: str) -> Path:
    """The goal index of a seed range, or an error naming the command that generates it."""
    index = paths.goal_index_path(source, seed, seeds)
    if not index.exists():
        command = f"gift run-stage goals --source {source} --seed {seed}" + (
            "" if seeds == "evaluation" else f" --seeds {seeds}")
        raise FileNotFoundError(f"no goals for the {seeds} seeds ({index}): run `{command}` first")
    return index


@task(name="evaluate")
def evaluate(params: Params, backbone: str, variant: str, benchmark: str, source: str, seed: int,
             setting: str | None = None, seeds: str = "evaluation", training_seed: int | None = None) -> dict:
    """Roll out one policy on one benchmark, in `setting` or else every setting of the benchmark's.

    `seeds`: the `evaluation` (test) range, or the `validation` range recipes are chosen on; a validation
    run writes its metrics to metrics/evaluate_validation/, apart from the test runs the report reads.
    `training_seed`: the fine-tune of that extra training run (paths.trained_variant) instead of the main one."""
    if variant != "base" and variant not in params.variants:
        raise ValueError(f"unknown policy variant {variant!r}; valid: ['base', *{sorted(params.variants)}]")
    if training_seed is not None and variant == "base":
        raise ValueError(f"training seed {training_seed}: the base policy is pretrained once; give a fine-tuned variant")
    trained_at = params.training_seed_of(training_seed)
    uses_goal = variant != "base" and params.variants[variant].goal
    settings = [setting] if setting else params.settings_of(benchmark)
    run = paths.trained_variant(variant, training_seed)
    name = evaluation_name(backbone, run, benchmark, source, seed)
    folder = paths.metrics_folder("evaluate", seeds)
    specs = rollouts.eval_specs(benchmark, benchmark_spec(params, benchmark).task_families, settings,
                                params.evaluate.trials_per_task, params.seed_offset_of(seeds))
    # goal_source: the goals of the table this run belongs to (base and baseline runs read none: uses_goal)
    tags = {"backbone": backbone, "variant": variant, "training_seed": str(trained_at), "benchmark": benchmark,
            "settings": ",".join(settings),
            "goal_source": source, "uses_goal": str(uses_goal).lower(), "goal_seed": str(seed), "eval_seeds": seeds}
    with stage_run(params, "evaluate", f"{folder}-{name}", tags=tags,
                   log_params={"trials_per_task": params.evaluate.trials_per_task}):
        goals = None
        if uses_goal:
            goals = load_goals(goal_index(source, seed, seeds), paths.goal_set_cache(source, seed, seeds))
            goals = {s.key: goals[s.key] for s in specs}
        started = time.perf_counter()
        summary = run_rollouts(params, str(paths.policy_dir(benchmark, backbone, run)), specs, goals)
        metrics = {
            "backbone": backbone, "policy": run, "variant": variant, "training_seed": trained_at,
            "benchmark": benchmark, "source": source, "seed": seed,
            "uses_goal": uses_goal, "seeds": seeds, "trials_per_task": params.evaluate.trials_per_task,
            "wall_seconds": time.perf_counter() - started,
            "settings": {s: setting_metrics([r for r in summary["records"] if r["setting"] == s], s)
                         for s in settings},
            "episodes": episode_records(summary["records"]),
        }
        write_metrics(paths.metrics_path(folder, name), metrics, log=False)
        mlflow.log_metrics({**headline_metrics(metrics["settings"]), "wall_seconds": metrics["wall_seconds"]})
        mlflow.log_table(pd.DataFrame(per_task_rows(metrics["settings"]), columns=PER_TASK_FIELDS),
                         artifact_file="per_task.json")
        mlflow.log_table(pd.DataFrame(metrics["episodes"], columns=EPISODE_FIELDS), artifact_file="episodes.json")
        return {s: m["success_mean"] for s, m in metrics["settings"].items()}


def headline_metrics(settings: dict[str, dict]) -> dict[str, float]:
    """The few numbers a compare view needs, named to sort first: the success mean in each setting
    (`success/VM`, `success/VA`) and over the settings (`success/mean`). Per task: `per_task.json`."""
    rates = {f"success/{setting_initials(setting)}": m["success_mean"] for setting, m in settings.items()}
    return {**rates, "success/mean": sum(rates.values()) / len(rates)}


PER_TASK_FIELDS = ("setting", "task", "success", "episode_length")
EPISODE_FIELDS = ("task", "setting", "seed", "success", "length")


def per_task_rows(settings: dict[str, dict]) -> list[dict]:
    """One row per setting and task: its success rate and mean episode length."""
    return [{"setting": setting, "task": task, "success": rate, "episode_length": m["episode_length"][task]}
            for setting, m in settings.items() for task, rate in m["success"].items()]


def episode_records(records: list[dict]) -> list[dict]:
    """The per-episode results (paired across policies by (setting, task, seed)), sorted."""
    rows = [{field: r[field] for field in EPISODE_FIELDS} for r in records]
    return sorted(rows, key=lambda r: (r["setting"], r["task"], r["seed"]))


def setting_metrics(records: list[dict], setting: str) -> dict:
    summary = rollouts.summarize([rollouts.EpisodeResult(**r) for r in records])
    per_task = summary["per_task"][setting]
    return {
        "episodes": summary["episodes"],
        "success": {t: v["success_rate"] for t, v in per_task.items()},
        "episode_length": {t: v["mean_length"] for t, v in per_task.items()},
        "success_mean": summary["per_setting"][setting]["success_rate"],
        "mean_episode_length": summary["per_setting"][setting]["mean_length"],
        "step_latency_ms": summary["step_latency_ms"], "reset_latency_ms": summary["reset_latency_ms"],
        "episode_seconds": summary["episode_seconds"],
    }
