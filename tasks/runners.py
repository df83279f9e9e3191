"""The Prefect task runner named in params (orchestration.task_runner): thread, dask or ray.

Dask and Ray start a local cluster of `workers` processes, or join an existing cluster named by
$GIFT_DASK_ADDRESS / $GIFT_RAY_ADDRESS (its workers need this repository and the venv at the same paths).
"""

from __future__ import annotations

import os

from prefect.task_runners import ThreadPoolTaskRunner


def task_runner(name: str, workers: int):
    if name == "thread":
        return ThreadPoolTaskRunner(max_workers=workers)
    if name == "dask":
        try:
            from prefect_dask import DaskTaskRunner
        except ImportError:
            raise RuntimeError("orchestration.task_runner: dask needs `pip install prefect-dask`") from None
        import dask

        # rollout shards start their own worker process, which a daemonic Dask worker may not do
        dask.config.set({"distributed.worker.daemon": False})
        address = os.environ.get("GIFT_DASK_ADDRESS")   # an existing cluster's scheduler, e.g. tcp://host:8786
        if address:
            return DaskTaskRunner(address=address)
        return DaskTaskRunner(cluster_kwargs={"n_workers": workers, "threads_per_worker": 1})
    if name == "ray":
        try:
            from prefect_ray import RayTaskRunner
        except ImportError:
            raise RuntimeError("orchestration.task_runner: ray needs `pip install prefect-ray`") from None
        address = os.environ.get("GIFT_RAY_ADDRESS")   # an existing cluster, e.g. ray://host:10001
        if address:
            return RayTaskRunner(address=address)
        return RayTaskRunner(init_kwargs={"num_cpus": workers})
    raise ValueError(f"orchestration.task_runner: unknown runner {name!r}; valid: ['thread', 'dask', 'ray']")
