"""MLflow bookkeeping for stages: one nested run per stage invocation under the pipeline's parent run.

The parent run is opened by `gift pipeline` (or a Prefect flow) and handed to the stage processes that
`dvc repro` starts through $GIFT_MLFLOW_PARENT_RUN. A stage run outside a pipeline is a top-level run.
Artifacts live beside the sqlite store (mlflow/artifacts), under a path relative to the clone's root.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import sqlite3
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path

import mlflow
from mlflow.exceptions import MlflowException

from gift_core.atomic import write_file
from gift_core.config import Params

PARENT_ENV = "GIFT_MLFLOW_PARENT_RUN"
# Tags that are also params, so the compare view can plot and group by them. One vocabulary with the
# Prefect tags (tasks/stage_flows.py): goal_source / goal_seed (the goals a run reads or makes), data_seed
# (the demonstrations' seed), eval_seeds (`evaluation` or `validation`: the rollout seed range), training_seed
# (the fine-tune's seed: params `seed` or one of extra_training_seeds).
AXES = ("backbone", "variant", "training_seed", "benchmark", "goal_source", "goal_seed", "eval_seeds", "uses_goal")

# MLflow 3's saved views are experiment tags (`mlflow.sharedViewState.<key>`, the UI's "Save as new view").
# gift's: the run name column wide enough for a stage run's name, and the columns that tell stage runs apart
# (MLflow's default shows Source, Models and Dataset, and cuts names at 190 px). `gift ui` opens the first.
SAVED_VIEW_TAG = "mlflow.sharedViewState."
RUN_NAME_COLUMN = "attributes.`Run Name`"
RUN_NAME_WIDTH = 460   # px: `gift: evaluate-mini-cogact-tabletop-ours_filtered-42` under its parent
RUNS_VIEW_COLUMNS = ("tags.`stage`", *(f"params.`{axis}`" for axis in ("variant", "backbone", "benchmark",
                                                                       "goal_source", "goal_seed")),
                     "metrics.`success/VM`", "metrics.`success/VA`", "metrics.`success/mean`")
BY_STAGE = {"aggregateFunction": "average", "groupByKeys": [{"mode": "tag", "groupByData": "stage"}]}
RUNS_VIEWS = {   # key -> (name, what it adds to the columns)
    "gift-stage-runs": ("gift: stage runs", {}),                           # nested under their pipeline run
    "gift-runs-by-stage": ("gift: runs by stage", {"groupBy": BY_STAGE}),  # every pipeline's, one group a stage
}
RUNS_VIEW_KEY = next(iter(RUNS_VIEWS))


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (subprocess.CalledProcessError, FileNotFoundError):
        return "unknown"


def cpu_model() -> str:
    """The CPU's model name (Linux /proc/cpuinfo), else what the platform says."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def provenance(params: Params, results: str) -> dict:
    """Where a result came from: the commit (`+dirty` if a tracked file other than the pipeline's own
    records, `results` and dvc.lock, differs from it), the CPU (its model and torch's capability: AVX2 or
    AVX512 decides the precision `auto` trains in), its cores and the profile."""
    from gift_core.hardware import capability

    commit = git_commit()
    changed = commit != "unknown" and subprocess.run(
        ["git", "diff", "--quiet", "HEAD", "--", ".", f":(exclude){results}", ":(exclude)dvc.lock"],
        capture_output=True).returncode != 0
    return {"git_commit": commit[:12] + ("+dirty" if changed else ""), "cpu": cpu_model(),
            "cpu_capability": capability().cpu, "cores": os.cpu_count(), "profile": params.profile}


def dvc_lock_hash() -> str:
    lock = Path("dvc.lock")
    return hashlib.sha256(lock.read_bytes()).hexdigest()[:16] if lock.exists() else "none"


def sqlite_path(uri: str) -> Path | None:
    return Path(uri.removeprefix("sqlite:///")) if uri.startswith("sqlite:///") else None


def artifact_root(uri: str) -> str | None:
    """mlflow/artifacts beside a sqlite store; relative if the store's path is (the default)."""
    db = sqlite_path(uri)
    return str(db.parent / "artifacts") if db else None


@contextmanager
def first_open_lock(uri: str):
    """Held while a process first opens a sqlite store: MLflow migrates an empty store's schema on first use,
    and processes migrating one at once fail (alembic), as stages started together in a fresh clone did."""
    db = sqlite_path(uri)
    if db is None:
        yield
        return
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.parent / f"{db.name}.lock", "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)   # released when the file closes
        yield


def configure(params: Params) -> str:
    """Point MLflow at the store and the experiment, creating either if needed; returns the experiment id."""
    uri = params.tracking.uri
    mlflow.set_tracking_uri(uri)
    with first_open_lock(uri):
        experiment = mlflow.get_experiment_by_name(params.tracking.experiment)
        if experiment is None:
            experiment_id = create_experiment(uri, params.tracking.experiment)
        else:
            experiment_id = experiment.experiment_id
    mlflow.set_experiment(experiment_id=experiment_id)
    return experiment_id


def create_experiment(uri: str, name: str) -> str:
    """Create the experiment with its artifact root under mlflow/artifacts, stored relative to the clone.

    MLflow makes every local artifact location absolute when it creates an experiment, so a moved clone
    would look for its artifacts at the old path. Runs inherit the experiment's location as stored, and
    MLflow reads a relative run artifact URI against the working directory (the clone's root: stages,
    `make ui`), so the experiment's row is set back to the relative path once, right after creation."""
    root = artifact_root(uri)
    try:
        experiment_id = mlflow.create_experiment(name, artifact_location=root)
    except MlflowException:   # created meanwhile by another process
        return mlflow.get_experiment_by_name(name).experiment_id
    if root and not Path(root).is_absolute():
        with sqlite3.connect(sqlite_path(uri)) as db:
            db.execute("UPDATE experiments SET artifact_location = ? WHERE experiment_id = ?",
                       (root, int(experiment_id)))
    save_runs_views(experiment_id)
    return experiment_id


def runs_view_state(key: str = RUNS_VIEW_KEY) -> dict:
    """A saved view's state: MLflow merges it over its defaults (the runs page's ui state keys)."""
    return {"selectedColumns": list(RUNS_VIEW_COLUMNS), "columnOrder": [RUN_NAME_COLUMN, *RUNS_VIEW_COLUMNS],
            "columnWidths": {RUN_NAME_COLUMN: RUN_NAME_WIDTH}, **RUNS_VIEWS[key][1]}


def save_runs_views(experiment_id: str) -> None:
    """Write gift's saved runs views into the experiment (a view again only when its state changed)."""
    client = mlflow.MlflowClient()
    tags = client.get_experiment(experiment_id).tags
    for key, (name, _) in RUNS_VIEWS.items():
        state = json.dumps(runs_view_state(key), sort_keys=True)
        old = json.loads(tags[SAVED_VIEW_TAG + key]) if SAVED_VIEW_TAG + key in tags else None
        if old and old.get("state") == state:
            continue
        now = int(time.time() * 1000)
        envelope = {"name": name, "createdAt": old["createdAt"] if old else now, "updatedAt": now, "state": state}
        client.set_experiment_tag(experiment_id, SAVED_VIEW_TAG + key, json.dumps(envelope))


def _flatten(prefix: str, value, out: dict) -> dict:
    if isinstance(value, dict):
        for key, item in value.items():
            _flatten(f"{prefix}.{key}" if prefix else str(key), item, out)
    else:
        out[prefix] = json.dumps(value) if isinstance(value, list) else value
    return out


def variant_first(run_name: str, variant: str | None) -> str:
    """`evaluate-mini-cogact-gift-tabletop-gt-42` -> `gift: evaluate-mini-cogact-tabletop-gt-42`: the runs table cuts
    long names, and what tells one stage's runs apart is mostly the policy variant."""
    rest = re.sub(rf"-{re.escape(variant)}(?=-|$)", "", run_name, count=1) if variant else run_name
    return run_name if rest == run_name else f"{variant}: {rest}"


@contextmanager
def stage_run(params: Params, stage: str, run_name: str, tags: dict | None = None, log_params: dict | None = None):
    """Open the MLflow run of one stage invocation, nested under the pipeline's parent run if there is one."""
    configure(params)
    all_tags = {"stage": stage, "git_commit": git_commit(), "params_hash": params.hash(),
                "dvc_lock_hash": dvc_lock_hash(), "profile": params.profile, **(tags or {})}
    parent = os.environ.get(PARENT_ENV)
    if parent:
        all_tags["mlflow.parentRunId"] = parent
    axes = {key: all_tags[key] for key in AXES if key in all_tags}
    # nested: a stage called in the pipeline's own process (stage processes find the parent in PARENT_ENV)
    with mlflow.start_run(run_name=variant_first(run_name, all_tags.get("variant")), tags=all_tags,
                          nested=mlflow.active_run() is not None) as run:
        mlflow.log_params({**axes, **_flatten("", log_params or {}, {})})
        yield run


@contextmanager
def pipeline_run(params: Params, name: str, settings: dict | None = None):
    """The parent run of one pipeline invocation; stage processes find it through the environment. `settings`
    (targets, jobs, ...) become params and tags. It ends FINISHED, FAILED on an error, KILLED when stopped (an
    error with `stopped` set, Ctrl-C, SIGTERM's SystemExit), with the failed stages (an error's `failed`) in
    the tag `failed_stages`."""
    configure(params)
    settings = {key: json.dumps(value) if isinstance(value, list) else str(value)
                for key, value in (settings or {}).items()}
    tags = {"stage": "pipeline", "git_commit": git_commit(), "params_hash": params.hash(), "profile": params.profile,
            **settings}
    run = mlflow.start_run(run_name=name, tags=tags)
    mlflow.log_params({"profile": params.profile, **settings})
    previous = os.environ.get(PARENT_ENV)
    os.environ[PARENT_ENV] = run.info.run_id
    status = "FINISHED"
    try:
        yield run
    except BaseException as error:
        if not (isinstance(error, SystemExit) and error.code in (0, None)):
            stopped = getattr(error, "stopped", False) or isinstance(error, (KeyboardInterrupt, SystemExit))
            status = "KILLED" if stopped else "FAILED"
            mlflow.set_tag("failed_stages", ", ".join(sorted(getattr(error, "failed", []))) or "none")
        raise
    finally:
        if previous is None:
            os.environ.pop(PARENT_ENV, None)
        else:
            os.environ[PARENT_ENV] = previous
        mlflow.end_run(status)


def write_metrics(path: Path, metrics: dict, log: bool = True) -> None:
    """Write a DVC metrics file atomically and log its numeric leaves to the active MLflow run, except
    those the run has as params (goal_seed, trials_per_task: settings, not results)."""
    write_file(path, json.dumps(metrics, indent=1, sort_keys=True))
    if log and mlflow.active_run():
        flat = _flatten("", metrics, {})
        logged = mlflow.get_run(mlflow.active_run().info.run_id).data.params
        mlflow.log_metrics({k.replace("/", "_"): float(v) for k, v in flat.items()
                            if isinstance(v, (int, float)) and not isinstance(v, bool) and k not in logged})
