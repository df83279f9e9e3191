"""Stage edit_quality over gift_core.quality: every goal source against the GT goal on the held-out triples
(pixels, placement of the task's objects, and the functional column read by a GIFT policy), plus goal grids."""

from __future__ import annotations

import mlflow
from prefect import task

from gift_core import paths
from gift_core.config import Params
from gift_core.editor.data import load_triples
from gift_core.editor.sources import build_source
from gift_core.quality import GoalReader, measure_edit_quality
from tasks.goals import source_context
from tasks.tracking import stage_run, write_metrics


def goal_reader(params: Params, triples) -> GoalReader | None:
    """The goal-quality backbone's GIFT policy on the held-out triples' episodes (the functional column); None for
    a lerobot backbone (its goals are images read through its own processors, not gift_core.goal_info's)."""
    from gift_core.data.dataset import load_episodes
    from gift_core.features import encode_episodes
    from gift_core.policies import LEROBOT_BACKBONES, load_policy

    benchmark, backbone = params.goal_quality.benchmark, params.goal_quality.backbone
    if backbone in LEROBOT_BACKBONES:
        return None
    episodes = load_episodes(paths.dataset_dir(benchmark), triples.episode_indices)
    if [e.instruction for e in episodes] != triples.instructions:
        raise ValueError("the held-out episodes do not line up with the held-out triples (re-run the split stage)")
    policy = load_policy(paths.policy_dir(benchmark, backbone, "gift"))
    return GoalReader(policy, episodes, encode_episodes(episodes, progress=True), params.seed)


@task(name="edit_quality")
def edit_quality(params: Params) -> dict:
    grid_dir = paths.REPORTS / "goal_grids"
    with stage_run(params, "edit_quality", "edit_quality"):
        triples = load_triples(paths.split_dir(params.goal_quality.benchmark), "eval")
        context = source_context(params)
        sources = [build_source(name, context) for name in params.goals.sources]
        results = measure_edit_quality(triples, sources, params.goals.seed, grid_dir, params.goal_quality.benchmark,
                                       reader=goal_reader(params, triples))
        write_metrics(paths.metrics_path("edit_quality", "quality"), results)
        mlflow.log_artifacts(str(grid_dir), "goal_grids")
        return results
