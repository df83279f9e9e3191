"""The whole graph on the smoke profile, in a fresh copy of the repo: real DVC, Prefect, MLflow (sqlite)."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from smoke_repo import run as _run

pytestmark = pytest.mark.slow   # the `smoke` fixture (tests/conftest.py) runs the whole pipeline once per session


def markdown_rows(text: str) -> list[list[str]]:
    """The body rows of the first Markdown table in `text`, cells stripped."""
    lines = [line for line in text.splitlines() if line.startswith("|")]
    return [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]


def test_reports_come_from_stage_metrics(smoke):
    """Every cell of the main table is the interval of its own run's episodes: base and the no-goal fine-tune
    from the `gt` runs (evaluate.goal_source), GIFT from the gt and the editor's (`ours`) runs, the differences
    paired by seed; the summary holds the same runs' means."""
    from gift_core import stats

    repo = smoke["repo"]
    tables = repo / "reports" / "tables"
    tasks = ["pick", "drawer"]

    def episodes(policy: str, source: str) -> list[dict]:
        path = repo / "metrics" / "evaluate" / f"mini-cogact-{policy}-tabletop-{source}-42.json"
        return json.loads(path.read_text())["episodes"]

    runs = {"mini-cogact": episodes("base", "gt"), "mini-cogact+GIFT (GT goals)": episodes("gift", "gt"),
            "mini-cogact+GIFT (editor goals)": episodes("gift", "ours"),
            "mini-cogact+fine-tune, no goal": episodes("baseline", "gt")}
    series = {label.removeprefix("mini-cogact+") if "+" in label else "base": label for label in runs}
    rows = markdown_rows((tables / "main_tabletop.md").read_text())
    checked = set()
    for setting, label, *cells in rows:
        assert setting == "VM" and len(cells) == len(tasks) + 1, (setting, label, cells)
        if label.startswith("Δ "):
            gift, reference = label.removeprefix("Δ mini-cogact: ").split(" − ")
            pair = [runs[series[gift]], runs[series[reference]]]
            expected = [stats.difference_interval(stats.paired_outcomes(pair, "visual_matching", group), 0, 1)
                        .percent(signed=True) for group in [[t] for t in tasks] + [tasks]]
        else:
            run = [e for e in runs[label] if e["setting"] == "visual_matching"]
            expected = [stats.wilson(sum(e["success"] for e in run if e["task"] == t),
                                     sum(e["task"] == t for e in run)).percent() for t in tasks]
            expected.append(stats.average_intervals(stats.paired_outcomes([run], "visual_matching", tasks))[0]
                            .percent())
        assert cells == expected, (label, cells, expected)
        checked.add(label)
    assert set(runs) | {"Δ mini-cogact: GIFT (GT goals) − base"} <= checked, checked
    summary = json.loads((repo / "metrics" / "summary" / "tabletop-mini-cogact.json").read_text())
    for policy, label in (("base", "mini-cogact"), ("gift", "mini-cogact+GIFT (GT goals)"),
                          ("baseline", "mini-cogact+fine-tune, no goal")):
        run = json.loads((repo / "metrics" / "evaluate" / f"mini-cogact-{policy}-tabletop-gt-42.json").read_text())
        assert summary[policy]["VM"] == round(run["settings"]["visual_matching"]["success_mean"], 4), policy
    assert "Metrics files not read" not in (tables / "README.md").read_text()   # a fresh run leaves none
    for name in ("ablation_injection", "ablation_modality", "ablation_goal_quality", "seed_robustness", "overhead",
                 "edit_quality"):
        assert (tables / f"{name}.md").exists(), name
    assert (repo / "reports" / "figures" / "main_tabletop.png").stat().st_size > 1000
    assert list((repo / "reports" / "goal_grids").glob("*.png"))
    for plot in ("pretrain_tabletop.png", "finetune_tabletop.png"):
        assert (repo / "reports" / "plots" / plot).stat().st_size > 1000, plot
    videos = {p.name for p in (repo / "reports" / "videos").glob("*.mp4")}   # pick and drawer, 1 seed
    assert videos == {"tabletop-mini-cogact-pick-100000.mp4", "tabletop-mini-cogact-drawer-100000.mp4",
                      "tabletop-mini-cogact-drawer-100000-ours.mp4"}, videos   # + the editor's goals on drawer


def test_goals_fan_out_over_mapped_shards(smoke):
    """The editor source ran as two mapped Prefect tasks (two editors loaded side by side) and covered
    every ablation episode: 2 families x 2 trials in the ablation setting."""
    metrics = json.loads((smoke["repo"] / "metrics" / "goals" / "ours-42.json").read_text())
    assert metrics["shards"] == 2 and metrics["episodes"] == 4 and metrics["generated"] == 4, metrics


def test_the_pipeline_records_its_start_up_for_the_plan(smoke):
    """logs/pipeline.json: the wall time outside the stages of the `gift pipeline` the fixture timed."""
    record = json.loads((smoke["repo"] / "logs" / "pipeline.json").read_text())
    stages = len(list((smoke["repo"] / "logs" / "stages").glob("*.json")))   # every stage ran once
    assert record["targets"] == "all" and record["stages_ran"] == stages, (record, stages)
    assert 0.9 * smoke["seconds"] <= record["wall_seconds"] <= smoke["seconds"], (record, smoke["seconds"])
    assert 0 < record["start_up_seconds"] and 0 <= record["wrap_up_seconds"]
    assert record["start_up_seconds"] + record["wrap_up_seconds"] < record["wall_seconds"]


def test_second_repro_is_a_no_op(smoke):
    result = _run(["dvc", "repro"], smoke["repo"], smoke["server_env"])
    assert "Running stage" not in result.stdout, result.stdout


def test_changing_one_param_reruns_only_its_dependents(smoke):
    repo = smoke["repo"]
    original = (repo / "params.yaml").read_text()
    params = yaml.safe_load(original)
    params["finetune"]["lr"] = params["finetune"]["lr"] * 2
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    try:
        status = json.loads(_run(["dvc", "status", "--json"], repo, smoke["env"]).stdout)
    finally:
        (repo / "params.yaml").write_text(original)
    changed = {stage.split(":")[-1] for stage in status}
    assert any(s.startswith("finetune@") for s in changed), changed
    assert not {"make_dataset", "split", "features", "editor_pretrain", "editor_lora"} & changed, changed
    assert not any(s.startswith(("pretrain@", "goals@")) for s in changed), changed


def test_mlflow_run_tree(smoke, monkeypatch):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{smoke['repo'] / 'mlflow' / 'mlflow.db'}")
    experiment = client.get_experiment_by_name("gift")
    runs = client.search_runs([experiment.experiment_id], max_results=1000)
    parents = [r for r in runs if r.data.tags.get("stage") == "pipeline"]
    assert parents, "no pipeline parent run"
    parent = parents[-1]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    stages = {r.data.tags["stage"] for r in children}
    assert {"make_dataset", "split", "pretrain", "finetune", "goals", "evaluate", "report"} <= stages, stages
    for run in children:
        assert run.data.tags["params_hash"] == parent.data.tags["params_hash"]
        assert len(run.data.tags["git_commit"]) == 40
    evaluations = [r for r in children if r.data.tags["stage"] == "evaluate"]
    assert all("success/VM" in r.data.metrics for r in evaluations)
    assert {r.data.tags["variant"] for r in evaluations} >= {"base", "gift"}
    for run in evaluations:
        assert {"backbone", "variant", "benchmark", "goal_source", "goal_seed", "trials_per_task"} \
            <= set(run.data.params)
        assert "goal_seed" not in run.data.metrics and run.data.tags["uses_goal"] in ("true", "false")
    monkeypatch.chdir(smoke["repo"])   # artifact locations are relative to the clone
    episodes = client.load_table(experiment.experiment_id, "episodes.json", run_ids=[evaluations[0].info.run_id])
    assert set(episodes.columns) == {"task", "setting", "seed", "success", "length"} and len(episodes) > 0


def test_prefect_flow_runs_nest_under_the_pipeline(smoke):
    from prefect import get_client
    from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterName, FlowRunFilterParentFlowRunId
    from prefect.settings import PREFECT_API_URL, temporary_settings

    with temporary_settings({PREFECT_API_URL: smoke["server_env"]["PREFECT_API_URL"]}), \
            get_client(sync_client=True) as client:
        named = FlowRunFilter(name=FlowRunFilterName(like_="pipeline all smoke"))
        parents = client.read_flow_runs(flow_run_filter=named)
        assert len(parents) == 1 and parents[0].state.is_completed()
        tags = dict(t.split(":", 1) for t in parents[0].tags)   # what the name leaves out, as in MLflow's parent run
        assert tags["profile"] == "smoke" and tags["targets"] == "all" and tags["jobs"].isdigit(), parents[0].tags
        assert len(tags["git_commit"]) == 40, parents[0].tags
        children = client.read_flow_runs(flow_run_filter=FlowRunFilter(
            parent_flow_run_id=FlowRunFilterParentFlowRunId(any_=[parents[0].id])), limit=200)
    names = {c.name for c in children}
    assert {"pretrain mini-cogact tabletop", "finetune mini-cogact gift tabletop", "editor_lora"} <= names, names
    assert any("stage:evaluate" in c.tags and "variant:gift" in c.tags for c in children)


def test_served_deployment_run_completes(smoke):
    repo, env = smoke["repo"], smoke["server_env"]
    log = open(repo.parent / "serve.log", "w")
    serving = subprocess.Popen([sys.executable, "-m", "flows.serve", "--no-server"], cwd=repo, env=env,
                               stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.time() + 120
        while True:
            listed = _run(["prefect", "deployment", "ls"], repo, env, check=False).stdout
            if "gift-ablation/injection" in listed or time.time() > deadline:
                break
            time.sleep(2)
        assert "gift-ablation/injection" in listed, listed
        result = _run(["prefect", "deployment", "run", "gift-ablation/injection", "--watch",
                       "--watch-timeout", "600"], repo, env, timeout=700)
        assert "Completed" in result.stdout + result.stderr
    finally:
        serving.terminate()
        serving.wait(timeout=30)
        log.close()


def test_flow_runs_without_a_server(smoke):
    code = "from flows.pipelines import gift_seeds; r = gift_seeds(); print('STAGES', [x['stage'] for x in r])"
    result = _run([sys.executable, "-c", code], smoke["repo"], smoke["env"], timeout=600)
    assert "STAGES" in result.stdout and "'report'" in result.stdout, result.stdout


def test_a_goal_policy_is_evaluated_on_the_validation_seeds(smoke, tmp_path):
    """Recipes are chosen on the validation seeds: `run-stage goals --seeds validation` caches their goals, and
    `run-stage evaluate --seeds validation` of a GIFT policy reads them (it failed with a KeyError before: the
    goal index held the evaluation seeds only). Without them: tests/test_goals.py."""
    from smoke_repo import copy_finished_repo

    repo = tmp_path / "repo"
    copy_finished_repo(smoke["repo"], repo)
    env = {**smoke["server_env"], "PYTHONPATH": str(repo), "PREFECT_HOME": str(repo / ".prefect")}   # no ephemeral server
    stage = [sys.executable, "-m", "tasks.cli", "run-stage"]
    evaluate = stage + ["evaluate", "--backbone", "mini-cogact", "--variant", "gift", "--benchmark", "tabletop",
                        "--source", "gt", "--seed", "42", "--seeds", "validation"]
    _run(stage + ["goals", "--source", "gt", "--seed", "42", "--seeds", "validation"], repo, env)
    index = json.loads((repo / "goals" / "index" / "gt-42-validation.json").read_text())
    params = yaml.safe_load((repo / "params.yaml").read_text())
    validation, trials = params["evaluate"]["validation_seed_offset"], params["evaluate"]["trials_per_task"]
    assert {int(key.rsplit("/", 1)[1]) for key in index} == set(range(validation, validation + trials))
    _run(evaluate, repo, env)
    [metrics] = (repo / "metrics" / "evaluate_validation").glob("*.json")
    episodes = json.loads(metrics.read_text())["episodes"]
    tasks = params["benchmarks"]["tabletop"]["task_families"]
    assert sorted((e["task"], e["seed"]) for e in episodes) == sorted(
        (t, s) for t in tasks for s in range(validation, validation + trials))


def test_a_benchmark_budget_reaches_its_training_stages(smoke, tmp_path):
    """`benchmarks.<name>.finetune` (and `.pretrain`) replace the sections' keys for that benchmark alone: the
    stages that read them go stale, and the fine-tune trains exactly the benchmark's steps."""
    from smoke_repo import copy_finished_repo

    repo = tmp_path / "repo"
    copy_finished_repo(smoke["repo"], repo)
    env = {**smoke["server_env"], "PYTHONPATH": str(repo), "PREFECT_HOME": str(repo / ".prefect")}
    params = yaml.safe_load((repo / "params.yaml").read_text())
    assert params["finetune"]["steps"] is None          # the smoke fine-tune is one epoch
    params["benchmarks"]["tabletop"]["finetune"] = {"steps": 3}
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    changed = {stage.split(":")[-1] for stage in json.loads(_run(["dvc", "status", "--json"], repo, env).stdout)}
    assert {s for s in changed if s.startswith("finetune@")} and not {"editor_pretrain", "editor_lora"} & changed
    assert not {s for s in changed if s.startswith(("make_dataset@", "split@", "features@", "pretrain@"))
                or (s.startswith("evaluate@") and "-base-" in s)}, changed   # the base is trained and evaluated once
    _run([sys.executable, "-m", "tasks.cli", "run-stage", "finetune", "--backbone", "mini-cogact", "--variant",
          "gift", "--benchmark", "tabletop"], repo, env)
    metrics = json.loads((repo / "metrics" / "finetune" / "tabletop-mini-cogact-gift.json").read_text())
    assert metrics["steps"] == 3


def test_an_extra_training_run_fine_tunes_gift_and_its_twin_again_and_the_report_pools_them(smoke, tmp_path):
    """extra_training_seeds: [1] adds a fine-tune and a test evaluation of gift and baseline at fine-tune seed 1,
    from the same base; the main matrix's stay as they are. The training-runs table shows GIFT − twin in each run
    (run 0's is the main table's) and pooled over both, from the four runs' episodes."""
    from gift_core import stats
    from gift_core.config import load_params
    from smoke_repo import copy_finished_repo, zygote
    from tasks.policy import finetune

    repo = tmp_path / "repo"
    copy_finished_repo(smoke["repo"], repo)
    env = {**smoke["server_env"], "PYTHONPATH": str(repo), "PREFECT_HOME": str(repo / ".prefect")}
    params = yaml.safe_load((repo / "params.yaml").read_text())
    params["extra_training_seeds"] = [1]
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    changed = {stage.split(":")[-1] for stage in json.loads(_run(["dvc", "status", "--json"], repo, env).stdout)}
    new = {f"{stage}@mini-cogact-{variant}-tabletop-1" for stage in ("finetune_training_run", "evaluate_training_run")
           for variant in ("gift", "baseline")} | {"goal_info_training_run@mini-cogact-tabletop-1"}
    assert new <= changed and "report" in changed, changed
    assert not any(s.startswith(("pretrain@", "finetune@", "evaluate@")) for s in changed), changed
    with pytest.raises(ValueError, match=r"training seed 2 is not in extra_training_seeds \[1\]"):
        finetune.fn(load_params(repo / "params.yaml"), "mini-cogact", "gift", "tabletop", training_seed=2)

    with zygote(repo, env) as (forked_env, forked):   # forked as under `gift pipeline`: no import per stage
        out = _run(["dvc", "repro", "report"], repo, forked_env).stdout
    ran = {line.split("'")[1] for line in out.splitlines() if line.startswith("Running stage")}
    assert ran == new | {"report"}, ran     # the main matrix's stages stay cached
    record = json.loads((repo / "metrics" / "finetune" / "tabletop-mini-cogact-gift-seed1.json").read_text())
    assert record["training_seed"] == 1
    weights = [(repo / "models" / "policies" / "tabletop" / f"mini-cogact-{name}" / "model.safetensors").read_bytes()
               for name in ("gift", "gift-seed1")]
    assert weights[0] != weights[1]          # another fine-tune, not a copy

    def episodes(policy: str) -> list[dict]:
        path = repo / "metrics" / "evaluate" / f"mini-cogact-{policy}-tabletop-gt-42.json"
        return json.loads(path.read_text())["episodes"]

    rerun = json.loads((repo / "metrics" / "evaluate" / "mini-cogact-gift-seed1-tabletop-gt-42.json").read_text())
    assert (rerun["policy"], rerun["variant"], rerun["training_seed"]) == ("gift-seed1", "gift", 1)
    tasks = params["benchmarks"]["tabletop"]["task_families"]
    [row] = markdown_rows((repo / "reports" / "tables" / "training_runs_tabletop.md").read_text())
    main = {r[1]: r[-1] for r in markdown_rows((repo / "reports" / "tables" / "main_tabletop.md").read_text())}
    assert row[:3] == ["VM", "mini-cogact", main["Δ mini-cogact: GIFT (GT goals) − fine-tune, no goal"]]
    each = [stats.paired_outcomes([episodes(p)], "visual_matching", tasks)[0]
            for p in ("gift", "baseline", "gift-seed1", "baseline-seed1")]
    pooled = np.stack([(each[0] + each[2]) / 2, (each[1] + each[3]) / 2])
    assert row[-2:] == [stats.difference_interval(pooled, 0, 1).percent(signed=True), "2"]
    assert (repo / "reports" / "figures" / "training_runs_tabletop.png").stat().st_size > 1000

    # goal reading in each run: the main run's goal_info file, and the seed-1 GIFT's beside it
    from gift_core.report import goal_information_summary, interval_cell

    info = [json.loads((repo / "metrics" / "goal_info" / f"tabletop-mini-cogact{suffix}.json").read_text())
            for suffix in ("", "-seed1")]
    assert [(i["training_seed"], list(i["policies"])) for i in info] == [(0, ["gift"]), (1, ["gift-seed1"])]
    [row] = markdown_rows((repo / "reports" / "tables" / "training_runs_goal_information.md").read_text())
    assert row[:3] == ["tabletop", "mini-cogact", "all"] and row[3:] == [
        interval_cell(goal_information_summary(i["policies"][p], "tabletop")["all"], digits=3)
        for i, p in zip(info, ("gift", "gift-seed1"))]
    goal_table = markdown_rows((repo / "reports" / "tables" / "goal_information.md").read_text())
    assert {r[2] for r in goal_table} == {"gift"}   # the main table keeps the main run's
