"""MLflow bookkeeping on a real sqlite store: artifact root, params vs metrics, `gift timing`, `gift info`."""

from __future__ import annotations

import json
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
from tasks.cli import runs_view_url
from tasks.tracking import (RUN_NAME_COLUMN, RUN_NAME_WIDTH, RUNS_VIEW_KEY, RUNS_VIEWS, SAVED_VIEW_TAG, configure, pipeline_run,
                            save_runs_views, stage_run, write_metrics)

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
            "goal_seed": "42", "uses_goal": "false"}
    with stage_run(params, "evaluate", name, tags=tags, log_params={"trials_per_task": 2}) as run:
        write_metrics(Path("metrics/evaluate/x.json"),
                      {"goal_seed": 42, "trials_per_task": 2, "settings": {"visual_matching": {"success_mean": 0.5}}})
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
                       "goal_source": "gt", "goal_seed": "42", "trials_per_task": "2"}.items():
        assert run.data.params[key] == value and key not in run.data.metrics
    assert run.data.tags["goal_source"] == "gt" and run.data.tags["uses_goal"] == "false"
    assert run.data.metrics["settings.visual_matching.success_mean"] == 0.5


def saved_view(client: MlflowClient, experiment_id: str, key: str = RUNS_VIEW_KEY) -> tuple[dict, dict]:
    envelope = json.loads(client.get_experiment(experiment_id).tags[SAVED_VIEW_TAG + key])
    return envelope, json.loads(envelope["state"])


def test_a_new_experiment_holds_the_saved_runs_views_that_gift_ui_opens(clone):
    experiment_id = configure(load_params())
    client = MlflowClient(STORE)
    grouped = saved_view(client, experiment_id, "gift-runs-by-stage")[1]["groupBy"]
    assert grouped["groupByKeys"] == [{"mode": "tag", "groupByData": "stage"}] and len(RUNS_VIEWS) == 2
    envelope, state = saved_view(client, experiment_id)
    assert envelope["name"] == "gift: stage runs" and isinstance(envelope["createdAt"], int)
    assert state["columnWidths"][RUN_NAME_COLUMN] == RUN_NAME_WIDTH and state["columnOrder"][0] == RUN_NAME_COLUMN
    assert "params.`variant`" in state["selectedColumns"] and "metrics.`success/VM`" in state["selectedColumns"]
    assert f"viewStateShareKey={RUNS_VIEW_KEY}" in runs_view_url("http://127.0.0.1:5000", experiment_id)
    save_runs_views(experiment_id)   # unchanged: not rewritten
    assert saved_view(client, experiment_id)[0] == envelope
    stale = {**envelope, "state": json.dumps({"selectedColumns": []}), "updatedAt": 1}   # an older gift's view
    client.set_experiment_tag(experiment_id, SAVED_VIEW_TAG + RUNS_VIEW_KEY, json.dumps(stale))
    save_runs_views(experiment_id)
    rewritten, state_now = saved_view(client, experiment_id)
    assert state_now == state and rewritten["createdAt"] == envelope["createdAt"] and rewritten["updatedAt"] > 1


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


# the names before one vocabulary: the goal seed, the goal source and the seed range went by these
OLD_NAMES = {"seed", "source", "seeds"}


@pytest.mark.slow   # reads the runs of the smoke pipeline (tests/conftest.py `smoke`, run once per session)
def test_one_vocabulary_in_mlflow_params_tags_and_prefect_tags(smoke, monkeypatch):
    from prefect import get_client
    from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterTags
    from prefect.settings import PREFECT_API_URL, temporary_settings

    client = MlflowClient(tracking_uri=f"sqlite:///{smoke['repo'] / 'mlflow' / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("gift")
    runs = client.search_runs([experiment.experiment_id], max_results=1000)
    first = {}   # one stage run of each kind
    for run in runs:
        first.setdefault(run.data.tags["stage"], run)
    assert {"make_dataset", "goals", "evaluate", "videos", "pretrain", "finetune", "report"} <= set(first), set(first)
    for stage, run in first.items():
        names = set(run.data.params) | set(run.data.tags) | set(run.data.metrics)
        assert not OLD_NAMES & names, (stage, OLD_NAMES & names)
    assert first["make_dataset"].data.params["data_seed"] == "0"
    for stage in ("goals", "evaluate", "videos"):
        run = first[stage]
        for name in ("goal_source", "goal_seed"):
            assert run.data.params[name] == run.data.tags[name] and name not in run.data.metrics, (stage, name)
    evaluate = first["evaluate"].data
    assert evaluate.params["eval_seeds"] == "evaluation"
    # the headline metrics only (smoke: one setting); the per-task numbers are a table
    assert set(evaluate.metrics) == {"success/VM", "success/mean", "wall_seconds"}, set(evaluate.metrics)
    monkeypatch.chdir(smoke["repo"])   # artifact locations are relative to the clone
    per_task = client.load_table(experiment.experiment_id, "per_task.json", run_ids=[first["evaluate"].info.run_id])
    assert sorted(per_task["task"]) == ["drawer", "pick"] and set(per_task["setting"]) == {"visual_matching"}
    assert per_task["success"].mean() == pytest.approx(evaluate.metrics["success/VM"])

    with temporary_settings({PREFECT_API_URL: smoke["server_env"]["PREFECT_API_URL"]}), \
            get_client(sync_client=True) as prefect:
        flow_runs = [f for stage in first for f in prefect.read_flow_runs(
            flow_run_filter=FlowRunFilter(tags=FlowRunFilterTags(all_=[f"stage:{stage}"])), limit=200)]
    assert {"goals", "evaluate"} <= {t.split(":", 1)[1] for f in flow_runs for t in f.tags if t.startswith("stage:")}
    tagged = {}   # stage -> the (goal_source, goal_seed) pairs its flow runs are tagged with
    for flow_run in flow_runs:
        tags = dict(t.split(":", 1) for t in flow_run.tags if ":" in t)
        options = flow_run.parameters.get("options", {})   # a stage's flow run (not its rollout or goal shards)
        assert not OLD_NAMES & set(tags) and not OLD_NAMES & set(options), (flow_run.name, flow_run.tags, options)
        if tags["stage"] in ("goals", "evaluate"):
            tagged.setdefault(tags["stage"], set()).add((tags["goal_source"], tags["goal_seed"]))
    for stage in ("goals", "evaluate"):
        in_mlflow = {(r.data.tags["goal_source"], r.data.tags["goal_seed"])
                     for r in runs if r.data.tags["stage"] == stage}
        assert tagged[stage] == in_mlflow, stage


@pytest.mark.slow   # reads the runs of the smoke pipeline
def test_the_saved_runs_view_shows_what_the_stage_runs_log_and_fits_their_names(smoke):
    """Every column of gift's saved view is a param, metric or tag that the smoke pipeline's runs logged, and
    the run name column fits the longest run name (about 7.5 px a character at the UI's 13 px font, plus the
    nested run's indent, expander and colour dot)."""
    client = MlflowClient(tracking_uri=f"sqlite:///{smoke['repo'] / 'mlflow' / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("gift")
    _, state = saved_view(client, experiment.experiment_id)
    runs = client.search_runs([experiment.experiment_id], max_results=1000)
    logged = {"params": set(), "metrics": set(), "tags": set()}
    for run in runs:
        for kind in logged:
            logged[kind] |= set(getattr(run.data, kind))
    from gift_core.config import setting_initials
    from gift_core.sim.base import SETTINGS

    headline = {f"success/{setting_initials(s)}" for s in SETTINGS} | {"success/mean"}   # the smoke runs one setting
    for column in state["selectedColumns"]:
        kind, key = column.split(".", 1)
        key = key.strip("`")
        assert key in logged[kind] or (kind == "metrics" and key in headline), column
    assert {"success/VM", "success/mean"} <= logged["metrics"]
    longest = max(len(run.info.run_name) for run in runs)
    assert longest * 7.5 + 60 <= state["columnWidths"][RUN_NAME_COLUMN], longest
