"""Stage videos: the first episodes of every task, played by the base policy and by GIFT side by side."""

from __future__ import annotations

import mlflow
from prefect import task

from gift_core import paths, video
from gift_core.config import Params
from gift_core.evaluate import eval_specs
from gift_core.goals import load_goals
from gift_core.policies import load_policy
from tasks.tracking import stage_run

VIDEOS = paths.REPORTS / "videos"


@task(name="videos")
def videos(params: Params) -> dict:
    """On the ablation backbone and benchmark, in its setting, with the main results' goals."""
    backbone, benchmark, setting = params.ablations.backbone, params.ablations.benchmark, params.ablations.setting
    source, seed = params.evaluate.goal_source, params.goals.seed
    tags = {"backbone": backbone, "benchmark": benchmark, "goal_source": source, "goal_seed": str(seed)}
    with stage_run(params, "videos", "videos", tags=tags,
                   log_params={"episodes_per_task": params.videos.episodes_per_task}):
        if params.videos.episodes_per_task > params.evaluate.trials_per_task:
            raise ValueError(f"videos.episodes_per_task ({params.videos.episodes_per_task}) exceeds "
                             f"evaluate.trials_per_task ({params.evaluate.trials_per_task}): no goals for those seeds")
        policies = {name: load_policy(paths.policy_dir(benchmark, backbone, name)).eval() for name in ("base", "gift")}
        specs = eval_specs(benchmark, params.benchmarks[benchmark].task_families, [setting],
                           params.videos.episodes_per_task, params.evaluate.seed_offset)
        goals = load_goals(paths.goal_index_path(source, seed), paths.goal_cache_dir() / f"{source}-{seed}")
        outcomes = {}
        for spec in specs:
            path = VIDEOS / f"{benchmark}-{backbone}-{spec.task}-{spec.seed}.mp4"
            outcomes[path.name] = video.compare(policies, spec, goals[spec.key], path, params.dataset.image_size,
                                                params.videos.fps)
            mlflow.log_artifact(str(path), "videos")
        return outcomes
