"""MLflow bookkeeping for stages: one nested run per stage invocation under the pipeline's parent run.

The parent run is opened by `gift pipeline` (or a Prefect flow) and handed to the stage processes that
`dvc repro` starts through $GIFT_MLFLOW_PARENT_RUN. A stage run outside a pipeline is a top-level run.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from contextlib import contextmanager
from pathlib import Path

import mlflow

from gift_core.atomic import write_file
from gift_core.config import Params

PARENT_ENV = "GIFT_MLFLOW_PARENT_RUN"


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (subprocess.CalledProcessError, FileNotFoundError):
        return "unknown"


def dvc_lock_hash() -> str:
    lock = Path("dvc.lock")
    return hashlib.sha256(lock.read_bytes()).hexdigest()[:16] if lock.exists() else "none"


def configure(params: Params) -> None:
    uri = params.tracking.uri
    if uri.startswith("sqlite:///") and not uri.startswith("sqlite:////"):
        Path(uri.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
    mlflow.set_tracking_uri(uri)
    mlflow.set_experiment(params.tracking.experiment)


def _flatten(prefix: str, value, out: dict) -> dict:
    if isinstance(value, dict):
        for key, item in value.items():
            _flatten(f"{prefix}.{key}" if prefix else str(key), item, out)
    else:
        out[prefix] = json.dumps(value) if isinstance(value, list) else value
    return out


@contextmanager
def stage_run(params: Params, stage: str, run_name: str, tags: dict | None = None, log_params: dict | None = None):
    """Open the MLflow run of one stage invocation, nested under the pipeline's parent run if there is one."""
    configure(params)
    all_tags = {"stage": stage, "git_commit": git_commit(), "params_hash": params.hash(),
                "dvc_lock_hash": dvc_lock_hash(), "profile": params.profile, **(tags or {})}
    parent = os.environ.get(PARENT_ENV)
    if parent:
        all_tags["mlflow.parentRunId"] = parent
    with mlflow.start_run(run_name=run_name, tags=all_tags) as run:
        if log_params:
            flat = _flatten("", log_params, {})
            mlflow.log_params({k: v for k, v in flat.items()})
        yield run


@contextmanager
def pipeline_run(params: Params, name: str):
    """The parent run of one pipeline invocation; stage processes find it through the environment."""
    configure(params)
    tags = {"stage": "pipeline", "git_commit": git_commit(), "params_hash": params.hash(), "profile": params.profile}
    with mlflow.start_run(run_name=name, tags=tags) as run:
        previous = os.environ.get(PARENT_ENV)
        os.environ[PARENT_ENV] = run.info.run_id
        try:
            yield run
        finally:
            if previous is None:
                os.environ.pop(PARENT_ENV, None)
            else:
                os.environ[PARENT_ENV] = previous


def write_metrics(path: Path, metrics: dict, log: bool = True) -> None:
    """Write a DVC metrics file atomically and log its numeric leaves to the active MLflow run."""
    write_file(path, json.dumps(metrics, indent=1, sort_keys=True))
    if log and mlflow.active_run():
        flat = _flatten("", metrics, {})
        mlflow.log_metrics({k.replace("/", "_"): float(v) for k, v in flat.items()
                            if isinstance(v, (int, float)) and not isinstance(v, bool)})
