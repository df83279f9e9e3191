"""MLflow bookkeeping on a real sqlite store: artifact root, params vs metrics, `gift timing`, `gift info`."""

from __future__ import annotations

import os
import shutil
import sqlite3
from pathlib import Path

import mlflow
import pytest
from mlflow.tracking import MlflowClient
from typer.testing import CliRunner

from gift_core.config import load_params
from tasks.cli import app
from tasks.tracking import pipeline_run, stage_run, write_metrics

ROOT = Path(__file__).resolve().parent.parent
STORE = "sqlite:///mlflow/mlflow.db"   # the default params' store, relative to the clone


def forget_store() -> None:
    """MLflow caches one store and sqlite engine (its path made absolute) per process and URI: the relative
    URI names another file once the working directory (the clone) changes, which a stage process never sees."""
    from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore
    from mlflow.tracking._tracking_service.utils import _tracking_store_registry

    _tracking_store_registry._get_store_with_resolved_uri.cache_clear()
    for uri in [u for u in SqlAlchemyStore._engine_map if u.endswith("mlflow/mlflow.db")]:
        SqlAlchemyStore._engine_map.pop(uri).dispose()


@pytest.fixture
def clone(tmp_path, monkeypatch):
    """An empty clone root with the repo's params, as the working directory (stages run from the root)."""
    root = tmp_path / "clone"
    root.mkdir()
    shutil.copy(ROOT / "params.yaml", root / "params.yaml")
    monkeypatch.chdir(root)
    forget_store()   # an earlier in-process stage (another test) may have left its clone's store cached
    yield root
    forget_store()
    mlflow.set_tracking_uri(None)


def evaluate_like_run(params, name: str = "evaluate-x") -> str:
    tags = {"backbone": "mini-cogact", "variant": "base", "benchmark": "tabletop", "goal_source": "gt",
            "uses_goal": "false"}
    with stage_run(params, "evaluate", name, tags=tags, log_params={"seed": 42, "trials_per_task": 2}) as run:
        write_metrics(Path("metrics/evaluate/x.json"),
                      {"seed": 42, "trials_per_task": 2, "settings": {"visual_matching": {"success_mean": 0.5}}})
        Path("note.txt").write_text("hello")
        mlflow.log_artifact("note.txt", "notes")
        mlflow.log_table({"task": ["pick", "pick"], "seed": [100000, 100001], "success": [True, False]},
                         artifact_file="episodes.json")
    return run.info.run_id


def test_artifacts_live_under_mlflow_relative_to_the_clone(clone, tmp_path):
    run_id = evaluate_like_run(load_params())
    assert (clone / "mlflow" / "artifacts" / run_id / "artifacts" / "notes" / "note.txt").exists()
    assert not (clone / "mlruns").exists()
    with sqlite3.connect(clone / "mlflow" / "mlflow.db") as db:
        assert db.execute("SELECT artifact_location FROM experiments WHERE name = 'gift'").fetchone() == \
            ("mlflow/artifacts",)
    moved = tmp_path / "moved"
    forget_store()
    clone.rename(moved)
    os.chdir(moved)
    mlflow.set_tracking_uri(STORE)   # as a new process in the moved clone
    client = MlflowClient(STORE)
    assert {a.path for a in client.list_artifacts(run_id)} == {"notes", "episodes.json"}
    downloaded = client.download_artifacts(run_id, "notes/note.txt", str(tmp_path))
    assert Path(downloaded).read_text() == "hello"
    table = client.load_table(client.get_experiment_by_name("gift").experiment_id, "episodes.json", run_ids=[run_id])
    assert list(table["success"]) == [True, False]


def test_axes_are_params_and_settings_are_not_metrics(clone):
    run = MlflowClient(STORE).get_run(evaluate_like_run(load_params()))
    for key, value in {"backbone": "mini-cogact", "variant": "base", "benchmark": "tabletop",
                       "goal_source": "gt", "seed": "42", "trials_per_task": "2"}.items():
        assert run.data.params[key] == value and key not in run.data.metrics
    assert run.data.tags["goal_source"] == "gt" and run.data.tags["uses_goal"] == "false"
    assert run.data.metrics["settings.visual_matching.success_mean"] == 0.5


def test_timing_defaults_to_the_newest_pipeline_run_with_stages(clone):
    params = load_params()
    with pipeline_run(params, "pipeline-real") as real:
        evaluate_like_run(params, "evaluate-a")
    with pipeline_run(params, "pipeline-cached"):   # a fully cached deployment run: no stage runs
        pass
    runner = CliRunner()
    default = runner.invoke(app, ["timing"])
    assert default.exit_code == 0, default.output
    assert f"pipeline run {real.info.run_id} (pipeline-real)" in default.output and "evaluate" in default.output
    chosen = runner.invoke(app, ["timing", "--run", real.info.run_id])
    assert chosen.exit_code == 0 and real.info.run_id in chosen.output


def test_info_names_the_stage_environment_and_the_store(clone, monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    result = CliRunner().invoke(app, ["info"])
    assert result.exit_code == 0, result.output
    assert "MUJOCO_GL=egl" in result.output and "HF_HUB_OFFLINE=1" in result.output
    assert f"artifacts mlflow/artifacts -> {clone / 'mlflow' / 'artifacts'}" in result.output


def test_covered_seconds_counts_overlapping_stages_once():
    from tasks.cli import covered_seconds

    assert covered_seconds([(0, 10), (5, 12), (20, 25)]) == 17
    assert covered_seconds([(3, 4), (0, 10)]) == 10 and covered_seconds([]) == 0


def test_pipeline_jobs_come_from_the_environment_and_are_checked(monkeypatch):
    from flows.dvc_tasks import default_jobs

    monkeypatch.setenv("GIFT_PIPELINE_JOBS", "3")
    assert default_jobs() == 3
    monkeypatch.setenv("GIFT_PIPELINE_JOBS", "two")
    with pytest.raises(ValueError, match="GIFT_PIPELINE_JOBS must be a whole number >= 1, got 'two'"):
        default_jobs()
    monkeypatch.delenv("GIFT_PIPELINE_JOBS")
    assert default_jobs() >= 1
