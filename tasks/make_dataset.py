"""Stage make_dataset: record expert demonstrations into a LeRobot dataset."""

from __future__ import annotations

from prefect import task

from gift_core import paths
from gift_core.config import Params, benchmark_spec
from gift_core.data.dataset import write_dataset
from gift_core.data.record import record_demos
from gift_core.sim.registry import check_tasks, get_benchmark
from tasks.tracking import stage_run, write_metrics


@task(name="make_dataset", retries=0)
def make_dataset(params: Params, benchmark: str) -> dict:
    spec, families = params.dataset, benchmark_spec(params, benchmark)
    bench = get_benchmark(benchmark)
    check_tasks(bench, families.task_families)  # fail before anything is written
    with stage_run(params, "make_dataset", f"make_dataset-{benchmark}", tags={"benchmark": benchmark},
                   log_params={**spec.model_dump(exclude={"seed"}), "data_seed": spec.seed,
                               "task_families": families.task_families, **families.demos.model_dump()}):
        demos = families.demos
        episodes = record_demos(benchmark, families.task_families, setting=params.demo_settings_of(benchmark),
                                episodes_per_task=demos.episodes_per_task + demos.held_out_per_task,
                                image_size=spec.image_size, seed=spec.seed, wrist_camera=spec.wrist_camera,
                                workers=params.evaluate.workers)
        lengths: dict[str, list[int]] = {}

        def counted():
            for episode in episodes:
                lengths.setdefault(episode.task, []).append(len(episode))
                yield episode

        count = write_dataset(counted(), paths.dataset_dir(benchmark), repo_id=f"gift/{benchmark}",
                              image_size=spec.image_size, state_dim=bench.state_dim,
                              wrist_camera=spec.wrist_camera)
        metrics = {"episodes": count, "frames": sum(map(sum, lengths.values())),
                   "mean_length": {t: sum(v) / len(v) for t, v in lengths.items()}}
        write_metrics(paths.metrics_path("make_dataset", benchmark), metrics)
        return metrics
