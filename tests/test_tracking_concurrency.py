"""MLflow under concurrency: stage processes writing one sqlite store at once lose nothing.

`gift pipeline` runs stages side by side, each a process logging to mlflow/mlflow.db. Here N real processes
open stage runs under one pipeline run through tasks/tracking.py, as stages do, all released at the same
moment, each logging params, a metric at every step (one write each) and artifacts; then every run, param,
metric step and artifact must be in the store."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from gift_core.config import load_params
from tasks.tracking import pipeline_run

ROOT = Path(__file__).resolve().parent.parent
WORKERS, RUNS, STEPS = 4, 2, 100
# N interpreters importing mlflow, then 800 metric writes between them: 170 s on 2 cores at load ~15
pytestmark = pytest.mark.slow

WORKER = r"""
import sys, time
from pathlib import Path
import mlflow
from gift_core.config import load_params
from tasks.tracking import configure, stage_run

worker, runs, steps = map(int, sys.argv[1:4])
params = load_params("params.yaml", None)
configure(params)
print("ready", flush=True)
while not Path("go").exists():   # every worker starts logging at the same moment
    time.sleep(0.01)
started = time.perf_counter()
for r in range(runs):
    with stage_run(params, "evaluate", f"w{worker}-r{r}", tags={"backbone": f"w{worker}"},
                   log_params={"worker": worker, "run": r}):
        for step in range(steps):
            mlflow.log_metric("loss", worker * 1000 + r * 100 + step / steps, step=step)
        mlflow.log_metrics({"final": float(r), "worker": float(worker)})
        note = Path(f"note-{worker}-{r}.txt")
        note.write_text(f"{worker} {r}")
        mlflow.log_artifact(str(note), "notes")
print(f"done {time.perf_counter() - started:.1f}", flush=True)
"""


def released_together(scripts: list[list[str]], clone: Path, env: dict, timeout: float) -> list[tuple[int, str, str]]:
    """Run each `python -c` script (with its arguments) in `clone`; once every one has printed `ready`, create
    `go`, which each waits for, so their next step starts at the same moment. (returncode, stdout, stderr) each."""
    workers = [subprocess.Popen([sys.executable, "-c", *script], cwd=clone, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True) for script in scripts]
    try:
        for worker in workers:
            assert worker.stdout.readline().strip() == "ready", worker.communicate(timeout=60)[1][-3000:]
        (clone / "go").touch()
        outputs = [worker.communicate(timeout=timeout) for worker in workers]
    finally:
        for worker in workers:
            if worker.poll() is None:
                worker.kill()
    return [(worker.returncode, out, err) for worker, (out, err) in zip(workers, outputs)]


def test_concurrent_stage_processes_lose_no_run_metric_step_or_artifact(tmp_path, monkeypatch):
    clone = tmp_path / "clone"
    clone.mkdir()
    shutil.copy(ROOT / "params.yaml", clone / "params.yaml")
    monkeypatch.chdir(clone)
    params = load_params("params.yaml", None)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with pipeline_run(params, "pipeline-concurrent") as parent:   # the store exists, as under `gift pipeline`
        env["GIFT_MLFLOW_PARENT_RUN"] = parent.info.run_id
        outputs = released_together([[WORKER, str(w), str(RUNS), str(STEPS)] for w in range(WORKERS)], clone, env,
                                    timeout=240)
    for returncode, out, err in outputs:
        assert returncode == 0 and out.split()[0] == "done", err[-3000:]
    print("logging seconds per worker:", [out.split()[1] for _, out, _ in outputs])

    client = MlflowClient(tracking_uri=params.tracking.uri)
    experiment = client.get_experiment_by_name(params.tracking.experiment)
    runs = client.search_runs([experiment.experiment_id], f"tags.mlflow.parentRunId = '{parent.info.run_id}'",
                              max_results=1000)
    found = {run.info.run_name: run for run in runs}
    assert sorted(found) == sorted(f"w{w}-r{r}" for w in range(WORKERS) for r in range(RUNS))
    for w in range(WORKERS):
        for r in range(RUNS):
            run = found[f"w{w}-r{r}"]
            assert run.info.status == "FINISHED"
            assert run.data.params["worker"] == str(w) and run.data.params["run"] == str(r)
            assert run.data.metrics["final"] == r and run.data.metrics["worker"] == w
            history = client.get_metric_history(run.info.run_id, "loss")
            assert sorted(m.step for m in history) == list(range(STEPS))
            assert all(m.value == w * 1000 + r * 100 + m.step / STEPS for m in history)
            assert [a.path for a in client.list_artifacts(run.info.run_id, "notes")] == [f"notes/note-{w}-{r}.txt"]


FIRST_OPEN = r"""
import time
from pathlib import Path
from gift_core.config import load_params
from tasks.tracking import configure

params = load_params("params.yaml", None)
print("ready", flush=True)
while not Path("go").exists():
    time.sleep(0.005)
print("done", configure(params), flush=True)
"""


def test_stage_processes_that_open_a_fresh_store_at_once_all_start(tmp_path, monkeypatch):
    """Two `run-stage`s started together in a fresh clone (no `gift pipeline` to create the store first): each
    process's first MLflow call migrates the empty sqlite store, and all but one failed with alembic's "Online
    migration expected to match one row" (seen running goal_info stages side by side)."""
    clone = tmp_path / "clone"
    clone.mkdir()
    shutil.copy(ROOT / "params.yaml", clone / "params.yaml")
    monkeypatch.chdir(clone)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    outputs = released_together([[FIRST_OPEN]] * 3, clone, env, timeout=120)
    for returncode, _, err in outputs:
        assert returncode == 0, err[-3000:]
    assert len({out.split()[1] for _, out, _ in outputs}) == 1   # one experiment, the same id for all
