"""Probe (#11): the pipeline's tools on the Python 3.12 stack: a Prefect flow (ephemeral API), an MLflow run
in a sqlite store, and DVC's CLI. Run from the repo root with the 3.12 venv; writes only under a temp dir."""

import os
import subprocess
import sys
import tempfile
import time

tmp = tempfile.mkdtemp()
os.environ.update(PREFECT_HOME=f"{tmp}/prefect", PREFECT_SERVER_ANALYTICS_ENABLED="false")

import mlflow  # noqa: E402
from prefect import flow, task  # noqa: E402


@task
def double(x: int) -> int:
    return 2 * x


@flow
def tiny_flow(x: int) -> int:
    return double(x)


start = time.perf_counter()
assert tiny_flow(21) == 42
print(f"prefect flow ok in {time.perf_counter() - start:.1f}s")
mlflow.set_tracking_uri(f"sqlite:///{tmp}/mlflow.db")
with mlflow.start_run() as run:
    mlflow.log_metric("success", 0.5)
assert mlflow.get_run(run.info.run_id).data.metrics["success"] == 0.5
print("mlflow sqlite run ok")
print(subprocess.run([os.path.join(os.path.dirname(sys.executable), "dvc"), "--version"], capture_output=True,
                     text=True, check=True).stdout.strip(), "(dvc)")
