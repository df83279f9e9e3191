"""Stage split: deterministic train/eval split by episode plus the editor's (first, last, instruction) triples."""

from __future__ import annotations

from prefect import task

from gift_core import paths
from gift_core.config import Params, benchmark_spec
from gift_core.data.dataset import load_episodes
from gift_core.data.split import write_split
from tasks.tracking import stage_run, write_metrics


@task(name="split", retries=0)
def split(params: Params, benchmark: str) -> dict:
    spec = params.dataset
    held_out = benchmark_spec(params, benchmark).demos.held_out_per_task
    with stage_run(params, "split", f"split-{benchmark}", tags={"benchmark": benchmark}):
        episodes = load_episodes(paths.dataset_dir(benchmark))
        manifest = write_split(episodes, list(range(len(episodes))), paths.split_dir(benchmark),
                               dataset=str(paths.dataset_dir(benchmark)),
                               train_fraction=spec.train_fraction, seed=spec.seed, held_out_per_task=held_out)
        metrics = {"train_episodes": len(manifest["train"]), "eval_episodes": len(manifest["eval"])}
        write_metrics(paths.metrics_path("split", benchmark), metrics)
        return metrics
