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
from gift_core.data.split import read_manifest
from gift_core.features import encode_episodes
from gift_core.policies import LEROBOT_BACKBONES, load_policy
from tasks.tracking import stage_run, write_metrics


@task(name="goal_info")
def goal_info(params: Params, backbone: str, benchmark: str) -> dict:
    benchmark_spec(params, benchmark)
    with stage_run(params, "goal_info", f"goal_info-{backbone}-{benchmark}",
                   tags={"backbone": backbone, "benchmark": benchmark}):
        held_out = read_manifest(paths.split_dir(benchmark))["eval"]
        variants = [v for v in params.finetune.variants if params.variants[v].goal]
        if backbone in LEROBOT_BACKBONES:   # images through lerobot's dataset and processors
            policies = {v: measure.lerobot_goal_information(load_policy(paths.policy_dir(benchmark, backbone, v)),
                                                            paths.dataset_dir(benchmark), held_out, params.seed)
                        for v in variants}
        else:
            episodes = load_episodes(paths.dataset_dir(benchmark), held_out)
            features = encode_episodes(episodes, progress=True)
            policies = {v: measure.goal_information(load_policy(paths.policy_dir(benchmark, backbone, v)),
                                                    episodes, features, params.seed) for v in variants}
        metric = measure.LEROBOT_METRIC if backbone in LEROBOT_BACKBONES else measure.METRIC
        metrics = {"benchmark": benchmark, "backbone": backbone, "split": "eval", "episodes": len(held_out),
                   "metric": metric, "policies": policies}
        write_metrics(paths.metrics_path("goal_info", f"{benchmark}-{backbone}"), metrics)
        return {v: {c: r[c] for c in measure.CONDITIONS} for v, r in policies.items()}
