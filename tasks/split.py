"""Stage split: deterministic train/eval split by episode plus the editor's (first, last, instruction) triples."""

from __future__ import annotations

from prefect import task

from gift_core import paths
from gift_core.config import Params
from gift_core.data.dataset import load_episodes
from gift_core.data.split import write_split
from tasks.tracking import stage_run, write_metrics


@task(name="split", retries=0)
def split(params: Params) -> dict:
    spec = params.dataset
    with stage_run(params, "split", f"split-{spec.benchmark}"):
        episodes = load_episodes(paths.dataset_dir(spec.benchmark))
        manifest = write_split(episodes, list(range(len(episodes))), paths.split_dir(spec.benchmark),
                               dataset=str(paths.dataset_dir(spec.benchmark)),
                               train_fraction=spec.train_fraction, seed=spec.seed)
        metrics = {"train_episodes": len(manifest["train"]), "eval_episodes": len(manifest["eval"])}
        write_metrics(paths.metrics_path("split", spec.benchmark), metrics)
        return metrics
