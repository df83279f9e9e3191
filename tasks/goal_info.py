"""Stage goal_info@backbone-benchmark: does each goal-using policy read its goal? (gift_core.goal_info)

On the benchmark's held-out split: the eval episodes are encoded once with the frozen encoders (the
features stage caches the train split only), then every goal-using variant of `finetune.variants` (GIFT)
of this backbone is measured. The ablation variants are not (gift_core.goal_info takes any goal policy).
"""

from __future__ import annotations

from prefect import task

from gift_core import goal_info as measure
from gift_core import paths
from gift_core.config import Params, benchmark_spec
from gift_core.data.dataset import load_episodes
from gift_core.data.split import read_manifest
from gift_core.features import encode_episodes
from gift_core.policies import load_policy
from tasks.tracking import stage_run, write_metrics


@task(name="goal_info")
def goal_info(params: Params, backbone: str, benchmark: str) -> dict:
    benchmark_spec(params, benchmark)
    with stage_run(params, "goal_info", f"goal_info-{backbone}-{benchmark}",
                   tags={"backbone": backbone, "benchmark": benchmark}):
        manifest = read_manifest(paths.split_dir(benchmark))
        episodes = load_episodes(paths.dataset_dir(benchmark), manifest["eval"])
        features = encode_episodes(episodes, progress=True)
        policies = {}
        for variant in [v for v in params.finetune.variants if params.variants[v].goal]:
            policy = load_policy(paths.policy_dir(benchmark, backbone, variant))
            policies[variant] = measure.goal_information(policy, episodes, features, params.seed)
        metrics = {"benchmark": benchmark, "backbone": backbone, "split": "eval", "episodes": len(episodes),
                   "metric": measure.METRIC, "policies": policies}
        write_metrics(paths.metrics_path("goal_info", f"{benchmark}-{backbone}"), metrics)
        return {v: {c: r[c] for c in measure.CONDITIONS} for v, r in policies.items()}
