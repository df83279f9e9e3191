"""Stage videos: the first episodes of every task, played by the base policy and by GIFT side by side; for
the goal-dependent tasks (videos.goal_source_tasks) also GIFT with each other goal source next to GIFT
with the main results' goals."""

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


def compared_sources(params: Params) -> list[str]:
    """The other goal sources GIFT is evaluated with on the goal-quality benchmark and setting."""
    return [*params.evaluate.extra_goal_sources, *params.goal_quality.sources]


@task(name="videos")
def videos(params: Params) -> dict:
    """On the goal-quality backbone and benchmark, in its setting, at the goal seed of the main results."""
    quality = params.goal_quality
    backbone, benchmark, setting = quality.backbone, quality.benchmark, quality.setting
    main, seed = params.evaluate.goal_source, params.goals.seed
    tags = {"backbone": backbone, "benchmark": benchmark, "goal_source": main, "goal_seed": str(seed)}
    with stage_run(params, "videos", "videos", tags=tags,
                   log_params={"episodes_per_task": params.videos.episodes_per_task,
                               "goal_source_tasks": params.videos.goal_source_tasks}):
        if params.videos.episodes_per_task > params.evaluate.trials_per_task:
            raise ValueError(f"videos.episodes_per_task ({params.videos.episodes_per_task}) exceeds "
                             f"evaluate.trials_per_task ({params.evaluate.trials_per_task}): no goals for those seeds")
        base, gift = (load_policy(paths.policy_dir(benchmark, backbone, name)).eval() for name in ("base", "gift"))
        specs = eval_specs(benchmark, params.benchmarks[benchmark].task_families, [setting],
                           params.videos.episodes_per_task, params.evaluate.seed_offset)
        sources = [main, *(compared_sources(params) if params.videos.goal_source_tasks else [])]
        goals = {s: load_goals(paths.goal_index_path(s, seed), paths.goal_set_cache(s, seed)) for s in sources}
        size, outcomes = params.dataset.image_size, {}

        def write(name: str, recordings: dict[str, video.Recording]) -> None:
            path = video.write_mp4(video.side_by_side(recordings), VIDEOS / f"{name}.mp4", params.videos.fps)
            mlflow.log_artifact(str(path), "videos")
            outcomes[path.name] = {label: rec.success for label, rec in recordings.items()}

        for spec in specs:
            name = f"{benchmark}-{backbone}-{spec.task}-{spec.seed}"
            with_main = video.record(gift, spec, goals[main][spec.key], size, goal_source=main)
            write(name, {"base": video.record(base, spec, image_size=size), "GIFT": with_main})
            if spec.task in params.videos.goal_source_tasks:
                for source in sources[1:]:
                    other = video.record(gift, spec, goals[source][spec.key], size, goal_source=source)
                    write(f"{name}-{source}", {f"GIFT, {main} goal": with_main, f"GIFT, {source} goal": other})
        return outcomes
