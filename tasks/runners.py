"""The Prefect task runner named in params (orchestration.task_runner): thread, dask or ray."""

from __future__ import annotations

from prefect.task_runners import ThreadPoolTaskRunner


def task_runner(name: str, workers: int):
    if name == "thread":
        return ThreadPoolTaskRunner(max_workers=workers)
    if name == "dask":
        try:
            from prefect_dask import DaskTaskRunner
        except ImportError:
            raise RuntimeError("orchestration.task_runner: dask needs `pip install prefect-dask`") from None
        return DaskTaskRunner(cluster_kwargs={"n_workers": workers, "threads_per_worker": 1})
    if name == "ray":
        try:
            from prefect_ray import RayTaskRunner
        except ImportError:
            raise RuntimeError("orchestration.task_runner: ray needs `pip install prefect-ray`") from None
        return RayTaskRunner(init_kwargs={"num_cpus": workers})
    raise ValueError(f"orchestration.task_runner: unknown runner {name!r}; valid: ['thread', 'dask', 'ray']")
