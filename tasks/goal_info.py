"""Stage goal_info@backbone-benchmark: does each goal-using policy read its goal? (gift_core.goal_info)

On the benchmark's held-out split: the eval episodes are encoded once with the frozen encoders (the
features stage caches the train split only), then every goal-using variant of `finetune.variants` (GIFT)
of this backbone is measured. The ablation variants are not (gift_core.goal_info takes any goal policy).
A lerobot backbone (smolvla) is measured on the dataset's images through its own processors instead.
"""

from __future__ import annotations

from prefect import task

from gift_core import goal_info as measure
from gift_core import paths
from gift_core.config import Params, benchmark_spec
from gift_core.data.dataset import load_episodes
from gift_core.data.record import record_demos
from gift_core.data.split import read_manifest
from gift_core.features import encode_episodes
from gift_core.policies import LEROBOT_BACKBONES, load_policy
from tasks.tracking import stage_run, write_metrics


def validation_episodes(params: Params, benchmark: str) -> list:
    """Expert episodes on the validation seeds (evaluate.validation_seed_offset on), as many per task as the
    held-out split holds (at least 10): the goal-information set recipes are chosen on."""
    spec = benchmark_spec(params, benchmark)
    return list(record_demos(benchmark, spec.task_families, setting=params.dataset.setting,
                             episodes_per_task=max(10, spec.demos.held_out_per_task),
                             image_size=params.dataset.image_size, seed=params.seed_offset_of("validation"),
                             workers=params.evaluate.workers))


@task(name="goal_info")
def goal_info(params: Params, backbone: str, benchmark: str, seeds: str = "held_out",
              training_seed: int | None = None) -> dict:
    """seeds: `held_out` (the split's eval episodes; the pipeline) or `validation` (expert episodes on the
    validation seeds, mini families only; metrics/goal_info_validation/, outside the report).
    `training_seed`: one of extra_training_seeds, whose fine-tunes (`gift-seed1`) are measured instead (file
    `<benchmark>-<backbone>-seed1.json`, read by the training-runs tables, not the main goal-information ones)."""
    benchmark_spec(params, benchmark)
    if seeds not in ("held_out", "validation"):
        raise ValueError(f"goal_info: unknown seeds {seeds!r}; valid: held_out, validation")
    trained_at = params.training_seed_of(training_seed)
    suffix = paths.trained_variant("", training_seed)   # "" or "-seedK", as the policy folders are named
    run_name = f"goal_info-{backbone}-{benchmark}{suffix}" + ("" if seeds == "held_out" else "-validation")
    with stage_run(params, "goal_info", run_name, tags={"backbone": backbone, "benchmark": benchmark,
                                                         "eval_seeds": seeds, "training_seed": str(trained_at)}):
        held_out = read_manifest(paths.split_dir(benchmark))["eval"]
        variants = [paths.trained_variant(v, training_seed) for v in params.finetune.variants
                    if params.variants[v].goal]

        def policy(variant: str):
            return load_policy(paths.policy_dir(benchmark, backbone, variant))

        record = {"benchmark": benchmark, "backbone": backbone, "training_seed": trained_at}
        if seeds == "validation":
            if backbone in LEROBOT_BACKBONES:
                raise ValueError("goal_info --seeds validation: mini families only (lerobot reads a LeRobot dataset)")
            episodes = validation_episodes(params, benchmark)
            features = encode_episodes(episodes, progress=True)
            policies = {v: measure.goal_information(policy(v), episodes, features, params.seed) for v in variants}
            metrics = {**record, "split": "validation", "episodes": len(episodes), "metric": measure.METRIC,
                       "policies": policies}
            write_metrics(paths.metrics_path("goal_info_validation", f"{benchmark}-{backbone}{suffix}"), metrics)
            return {v: r["ratios"] for v, r in policies.items()}
        if backbone in LEROBOT_BACKBONES:   # images through lerobot's dataset and processors
            policies = {v: measure.lerobot_goal_information(policy(v), paths.dataset_dir(benchmark), held_out,
                                                            params.seed) for v in variants}
        else:
            episodes = load_episodes(paths.dataset_dir(benchmark), held_out)
            features = encode_episodes(episodes, progress=True)
            policies = {v: measure.goal_information(policy(v), episodes, features, params.seed) for v in variants}
        metric = measure.LEROBOT_METRIC if backbone in LEROBOT_BACKBONES else measure.METRIC
        metrics = {**record, "split": "eval", "episodes": len(held_out), "metric": metric, "policies": policies}
        write_metrics(paths.metrics_path("goal_info", f"{benchmark}-{backbone}{suffix}"), metrics)
        return {v: {c: r[c] for c in measure.CONDITIONS} for v, r in policies.items()}
