"""Prefect as a user meets it, on one real local server: the README's deployment command in a fresh shell,
stage flow runs named, tagged and nested under the pipeline's flow run, INFO logs in the UI only."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from prefect import flow, get_client
from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterParentFlowRunId, LogFilter, LogFilterFlowRunId
from prefect.settings import PREFECT_API_URL, temporary_settings

from tasks.prefect_server import drain_workers
from tasks.stage_flows import exported_flow_run
from smoke_repo import copy_checkout, register_stage

ROOT = Path(__file__).resolve().parent.parent
# one server start, a served deployment and a stage process (torch imports): 50-85 s on 2 busy cores
pytestmark = pytest.mark.slow
README = (ROOT / "README.md").read_text()


@pytest.fixture(scope="module")
def api_url(prefect_api):
    """The session's Prefect server (tests/conftest.py), as this module's settings."""
    with temporary_settings({PREFECT_API_URL: prefect_api}):
        yield prefect_api
        drain_workers()


def stage_env(api_url: str) -> dict:
    env = {**os.environ, "PREFECT_API_URL": api_url, "PYTHONPATH": str(ROOT), "PREFECT_LOGGING_LEVEL": "INFO",
           "PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL": "WARNING"}
    env.pop("GIFT_PROFILE", None)
    return env


def test_readme_deployment_command_works_in_a_fresh_shell(api_url, tmp_path):
    command = re.search(r"^(prefect deployment run 'gift-ablation/injection')\s", README, re.M).group(1)
    clone = tmp_path / "clone"
    copy_checkout(clone)
    serving = subprocess.Popen([sys.executable, "-m", "flows.serve", "--no-server"], cwd=clone,
                               env={**stage_env(api_url), "PYTHONPATH": str(clone)},
                               stdout=open(tmp_path / "serve.log", "w"), stderr=subprocess.STDOUT)
    try:
        with get_client(sync_client=True) as client:
            deadline = time.time() + 90
            while True:
                try:
                    client.read_deployment_by_name("gift-ablation/injection")
                    break
                except Exception:
                    assert time.time() < deadline and serving.poll() is None, "deployments never appeared"
                    time.sleep(1)
        assert f'url = "{api_url}"' in (clone / "prefect.toml").read_text()
        fresh_shell = {"HOME": str(tmp_path / "home"), "PATH": f"{Path(sys.executable).parent}:/usr/bin:/bin"}
        result = subprocess.run(["bash", "-c", command], cwd=clone, env=fresh_shell, capture_output=True,
                                text=True, timeout=120)
        assert result.returncode == 0, result.stdout + result.stderr
        assert "Created flow run" in result.stdout, result.stdout
    finally:
        serving.terminate()
        serving.wait(timeout=30)
    assert not (clone / "prefect.toml").exists()


def test_stage_flow_runs_nest_under_the_pipeline_flow_run(api_url):
    """A stage process (here `gift run-stage`, failing on a bad variant after its flow run started) becomes a
    named, tagged child of the pipeline's flow run, and its INFO logs reach the API but not the terminal."""
    stage = [sys.executable, "-m", "tasks.cli", "run-stage", "evaluate", "--backbone", "mini-cogact",
             "--variant", "nope", "--benchmark", "tabletop", "--source", "gt", "--seed", "42"]

    @flow(name="gift-pipeline")
    def pipeline() -> tuple[str, subprocess.CompletedProcess]:
        with exported_flow_run() as run_id:
            return run_id, subprocess.run(stage, cwd=ROOT, env=stage_env(api_url), capture_output=True, text=True)

    parent_id, result = pipeline()
    assert result.returncode == 1 and "unknown policy variant 'nope'" in result.stderr, result.stderr
    assert "Beginning" not in result.stdout + result.stderr
    with get_client(sync_client=True) as client:
        children = client.read_flow_runs(flow_run_filter=FlowRunFilter(
            parent_flow_run_id=FlowRunFilterParentFlowRunId(any_=[parent_id])))
        assert [c.name for c in children] == ["evaluate mini-cogact nope tabletop gt 42"]
        child = children[0]
        assert {"stage:evaluate", "backbone:mini-cogact", "variant:nope", "benchmark:tabletop"} <= set(child.tags)
        assert {"goal_source:gt", "goal_seed:42"} <= set(child.tags)   # MLflow's names (tasks/tracking.py AXES)
        assert child.state.is_failed() and child.parameters["options"]["variant"] == "nope"
        assert client.read_flow(child.flow_id).name == "evaluate"
        tracking = client.read_task_run(child.parent_task_run_id)
        assert str(tracking.flow_run_id) == parent_id and tracking.name == child.name
        logs = client.read_logs(LogFilter(flow_run_id=LogFilterFlowRunId(any_=[child.id])))
        assert any(log.level == 20 and "Beginning subflow run" in log.message for log in logs), \
            [log.message for log in logs]


# ---- the stage scheduler (flows/dvc_tasks.repro): real DVC stages as Prefect tasks, several at once ----

STAMP = "python -c \"import sys,time; s=time.time(); time.sleep({sleep}); open(sys.argv[1],'w').write(f'{{s}} {{time.time()}}')\" {out}"


def dvc_repo(root: Path, stages: dict[str, dict]) -> Path:
    """A DVC repository (no git) whose dvc.yaml holds `stages`."""
    import yaml

    root.mkdir(parents=True)
    subprocess.run(["dvc", "init", "--no-scm", "-q"], cwd=root, check=True)
    (root / "dvc.yaml").write_text(yaml.safe_dump({"stages": stages}))
    return root


def span(path: Path) -> tuple[float, float]:
    start, end = map(float, path.read_text().split())
    return start, end


@flow(name="repro-test")
def repro_flow(jobs: int, force: bool = False) -> list[dict]:
    from flows.dvc_tasks import repro

    return repro(jobs=jobs, force=force)


def test_independent_stages_run_side_by_side_and_a_dependent_waits(api_url, tmp_path, monkeypatch):
    repo = dvc_repo(tmp_path / "repo", {
        "a": {"cmd": STAMP.format(sleep=3, out="a.txt"), "outs": ["a.txt"]},
        "b": {"cmd": STAMP.format(sleep=3, out="b.txt"), "outs": ["b.txt"]},
        "c": {"cmd": STAMP.format(sleep=0, out="c.txt"), "deps": ["a.txt", "b.txt"], "outs": ["c.txt"]}})
    monkeypatch.chdir(repo)
    results = {r["stage"]: r for r in repro_flow(jobs=2)}
    assert all(results[s]["ran"] for s in "abc"), results
    (a0, a1), (b0, b1), (c0, _) = span(repo / "a.txt"), span(repo / "b.txt"), span(repo / "c.txt")
    assert max(a0, b0) < min(a1, b1), "a and b did not overlap"
    assert c0 >= max(a1, b1), "c started before the stages it depends on had finished"
    assert "Running stage 'a'" in (repo / "logs" / "stages" / "a.log").read_text()
    assert subprocess.run(["dvc", "status", "-q"], cwd=repo).returncode == 0   # dvc.lock holds all three

    started = time.perf_counter()
    again = repro_flow(jobs=2)
    assert not any(r["ran"] for r in again) and time.perf_counter() - started < 15, again   # no stage process

    repro_flow(jobs=1, force=True)
    (a0, a1), (b0, b1) = span(repo / "a.txt"), span(repo / "b.txt")
    assert a1 <= b0 or b1 <= a0, "jobs=1 ran two stages at once"


COPY = "python -c \"import sys; open(sys.argv[2],'w').write(open(sys.argv[1]).read() + '+')\" {dep} {out}"


def test_a_stage_restored_from_the_run_cache_reaches_its_dependents(api_url, tmp_path, monkeypatch):
    """Run, change a param, run, revert it, run: the reverted stage comes back from DVC's run-cache (its
    command does not run), and the stages downstream of it must follow it, so `dvc status` ends clean."""
    repo = dvc_repo(tmp_path / "repo", {
        "a": {"cmd": "python -c \"import yaml; open('a.txt','w').write(str(yaml.safe_load(open('params.yaml'))['x']))\"",
              "params": ["x"], "outs": ["a.txt"]},
        "b": {"cmd": COPY.format(dep="a.txt", out="b.txt"), "deps": ["a.txt"], "outs": ["b.txt"]},
        "c": {"cmd": COPY.format(dep="b.txt", out="c.txt"), "deps": ["b.txt"], "outs": ["c.txt"]},
        "d": {"cmd": STAMP.format(sleep=0, out="d.txt"), "outs": ["d.txt"]}})   # unrelated: never rerun
    monkeypatch.chdir(repo)
    runs = []
    for x in (1, 2, 1):
        (repo / "params.yaml").write_text(f"x: {x}\n")
        runs.append({r["stage"]: r for r in repro_flow(jobs=2)})
        assert (repo / "c.txt").read_text() == f"{x}++"
        assert subprocess.run(["dvc", "status", "-q"], cwd=repo).returncode == 0, \
            subprocess.run(["dvc", "status"], cwd=repo, capture_output=True, text=True).stdout
    restored = runs[-1]   # after the revert
    assert all(restored[s]["restored"] and restored[s]["changed"] and not restored[s]["ran"] for s in "abc"), restored
    assert not restored["d"]["changed"] and not restored["d"]["ran"]


def test_a_failed_stage_stops_what_depends_on_it(api_url, tmp_path, monkeypatch):
    from flows.dvc_tasks import StageFailed

    repo = dvc_repo(tmp_path / "repo", {
        "a": {"cmd": "python -c 'import sys; sys.exit(3)'", "outs": ["a.txt"]},
        "b": {"cmd": STAMP.format(sleep=1, out="b.txt"), "outs": ["b.txt"]},
        "c": {"cmd": STAMP.format(sleep=0, out="c.txt"), "deps": ["a.txt", "b.txt"], "outs": ["c.txt"]}})
    monkeypatch.chdir(repo)
    with pytest.raises(StageFailed, match=r"failed: \['a'\]; not run: \['c'\]"):
        repro_flow(jobs=2)
    assert (repo / "b.txt").exists() and not (repo / "c.txt").exists()
    assert "exited with 3" in (repo / "logs" / "stages" / "a.log").read_text()


STOP_SCRIPT = """
from prefect import flow
from flows.dvc_tasks import repro
print("started", flush=True)
flow(name="repro-stop")(lambda: repro(jobs=2))()
"""


def test_sigterm_to_the_pipeline_stops_every_running_stage(api_url, tmp_path):
    import psutil

    repo = dvc_repo(tmp_path / "repo", {name: {"cmd": "sleep 300", "outs": [f"{name}.txt"]} for name in "ab"})
    (tmp_path / "stop.py").write_text(STOP_SCRIPT)
    pipeline = subprocess.Popen([sys.executable, str(tmp_path / "stop.py")], cwd=repo, env=stage_env(api_url),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert pipeline.stdout.readline().strip() == "started"
        deadline, sleepers = time.time() + 60, []
        while len(sleepers) < 2 and time.time() < deadline:
            sleepers = [c for c in psutil.Process(pipeline.pid).children(recursive=True) if c.name() == "sleep"]
            time.sleep(0.2)
        assert len(sleepers) == 2, "the two stages never started"
        pipeline.send_signal(signal.SIGTERM)
        output = pipeline.communicate(timeout=60)[0]
        assert pipeline.returncode != 0 and "StageFailed: stopped: ['a', 'b'] were running" in output, output[-3000:]
        gone, alive = psutil.wait_procs(sleepers, timeout=10)
        assert not alive, f"left running: {[p.pid for p in alive]}"
    finally:
        if pipeline.poll() is None:
            pipeline.kill()


# ---- `gift pipeline` as a user runs it: its MLflow parent run and Prefect flow run tell how it ended ----

def pipeline_env(api_url: str | None, repo: Path, code: Path | None = None, **extra: str) -> dict:
    """`gift pipeline`'s environment in `repo`, running the project at `code` (default: the repo itself)."""
    env = {**stage_env(api_url or ""), "PYTHONPATH": str(code or repo), "PREFECT_HOME": str(repo / ".prefect"),
           "GIFT_PIPELINE_JOBS": "2", **extra}
    if not api_url:
        env.pop("PREFECT_API_URL")
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env['PATH']}"
    return env


def parent_runs(repo: Path) -> list:
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{repo}/mlflow/mlflow.db")
    experiment = client.get_experiment_by_name("gift")
    return client.search_runs([experiment.experiment_id], "tags.stage = 'pipeline'")


def pipeline_flow_run(name: str):
    from prefect.client.schemas.filters import FlowRunFilterName

    with get_client(sync_client=True) as client:
        [run] = client.read_flow_runs(flow_run_filter=FlowRunFilter(name=FlowRunFilterName(any_=[name])))
        children = client.read_flow_runs(flow_run_filter=FlowRunFilter(
            parent_flow_run_id=FlowRunFilterParentFlowRunId(any_=[run.id])))
    return run, children


def test_a_failed_pipeline_ends_failed_naming_the_stage(api_url, tmp_path):
    """`gift pipeline` with one failing stage: exit 1, the MLflow parent run FAILED with the stage in
    `failed_stages`, named (flow, targets, profile, start) as its Prefect flow run is, with its settings as params;
    the last line says what ran, what failed and where the logs are."""
    repo = dvc_repo(tmp_path / "repo", {
        "a": {"cmd": "python -c 'import sys; sys.exit(3)'", "outs": ["a.txt"]},
        "b": {"cmd": STAMP.format(sleep=0, out="b.txt"), "outs": ["b.txt"]},
        "c": {"cmd": STAMP.format(sleep=0, out="c.txt"), "deps": ["a.txt"], "outs": ["c.txt"]}})
    (repo / "params.yaml").write_text((ROOT / "params.yaml").read_text())
    env = pipeline_env(api_url, repo, ROOT, GIFT_ZYGOTE="")   # no zygote: these stages are not gift's
    result = subprocess.run([sys.executable, "-m", "tasks.cli", "pipeline"], cwd=repo, env=env, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 1, result.stdout + result.stderr
    last = result.stdout.strip().splitlines()[-1]
    assert last.startswith("stages: ran 1 (b)") and "failed 1 (a)" in last and "not run 1" in last, last
    assert "logs/stages/<stage>.log" in last
    [parent] = parent_runs(repo)
    assert parent.info.status == "FAILED" and parent.data.tags["failed_stages"] == "a"
    assert re.fullmatch(r"pipeline all embedded \d\d-\d\d \d\d:\d\d:\d\d", parent.info.run_name), parent.info.run_name
    assert parent.data.params["targets"] == "all" and parent.data.params["jobs"] == "2"
    assert parent.data.params["profile"] == "embedded" and "git_commit" in parent.data.tags
    flow_run, _ = pipeline_flow_run(parent.info.run_name)
    assert flow_run.state.is_failed()


SLEEPY = """import os, subprocess, time
from pathlib import Path

def sleepy(params, seed, **options):   # a stage with a worker process, that runs until it is stopped
    worker = subprocess.Popen(["sleep", "300"])
    Path("pids").mkdir(exist_ok=True)
    Path(f"pids/{seed}").write_text(f"{os.getpid()} {worker.pid}")
    time.sleep(300)
"""


@pytest.fixture(scope="module")
def sleepy_repo(tmp_path_factory):
    """A copy of the checkout whose dvc.yaml is two gift stages (`run-stage sleepy`) that run until stopped."""
    import yaml

    repo = tmp_path_factory.mktemp("sleepy") / "repo"
    repo.mkdir()
    copy_checkout(repo)
    register_stage(repo, "sleepy", SLEEPY)
    subprocess.run(["dvc", "init", "--no-scm", "-f", "-q"], cwd=repo, check=True)
    (repo / "dvc.yaml").write_text(yaml.safe_dump({"stages": {
        name: {"cmd": f"python -m tasks.cli run-stage sleepy --seed {seed}", "outs": [f"{name}.txt"]}
        for seed, name in enumerate("ab", 1)}}))
    return repo


def start_sleepy_pipeline(repo: Path, env: dict) -> tuple[subprocess.Popen, list]:
    """`gift pipeline` in `repo`, once both stages run; returns it and every process under it then."""
    import psutil

    shutil.rmtree(repo / "pids", ignore_errors=True)
    pipeline = subprocess.Popen([sys.executable, "-m", "tasks.cli", "pipeline"], cwd=repo, env=env,
                                stdout=open(repo / "pipeline.log", "w"), stderr=subprocess.STDOUT)
    deadline = time.time() + 240   # a Prefect server (SIGKILL test) and the zygote's preload come first
    while len(list((repo / "pids").glob("*"))) < 2 and time.time() < deadline and pipeline.poll() is None:
        time.sleep(0.5)
    time.sleep(0.5)
    assert len(list((repo / "pids").glob("*"))) == 2, (repo / "pipeline.log").read_text()[-3000:]
    stage_pids = {int(pid) for f in (repo / "pids").glob("*") for pid in f.read_text().split()}
    family = psutil.Process(pipeline.pid).children(recursive=True)
    assert stage_pids <= {p.pid for p in family}, "the stages do not run under the pipeline"
    return pipeline, family


def none_left(family: list, seconds: float) -> list:
    import psutil

    gone, alive = psutil.wait_procs(family, timeout=seconds)
    return [(p.pid, p.cmdline()) for p in alive if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]


def test_sigterm_to_gift_pipeline_leaves_nothing_and_ends_killed(api_url, sleepy_repo):
    """SIGTERM to `gift pipeline` while two stages run (in the zygote): within 60 s it exits 1 and nothing it
    started is left (dvc, stage clients, zygote and its children, their workers); the MLflow parent run is KILLED
    naming both stages; no stage flow run is left unfinished in Prefect."""
    pipeline, family = start_sleepy_pipeline(sleepy_repo, pipeline_env(api_url, sleepy_repo))
    try:
        pipeline.send_signal(signal.SIGTERM)
        assert pipeline.wait(timeout=60) == 1, (sleepy_repo / "pipeline.log").read_text()[-3000:]
        assert not none_left(family, 10)
    finally:
        pipeline.kill()
    output = (sleepy_repo / "pipeline.log").read_text()
    assert "stopped: ['a', 'b'] were running" in output and "failed 2 (a, b)" in output, output[-3000:]
    parent = max(parent_runs(sleepy_repo), key=lambda run: run.info.start_time)
    assert parent.info.status == "KILLED" and parent.data.tags["failed_stages"] == "a, b"
    flow_run, children = pipeline_flow_run(parent.info.run_name)
    assert sorted(c.name for c in children) == ["sleepy 1", "sleepy 2"]
    assert all(c.state.is_final() and not c.state.is_completed() for c in children), [c.state for c in children]


@pytest.mark.parametrize("zygote", ["on", "off"])
def test_sigkill_of_gift_pipeline_leaves_nothing(sleepy_repo, tmp_path, zygote):
    """SIGKILL of `gift pipeline` alone (no handler runs): within 45 s nothing it started is left, its own
    Prefect server included (about 12 s to stop); also where the stages run in processes of their own (no
    zygote: GIFT_ZYGOTE empty, or an environment the zygote's preloaded libraries would have read otherwise)."""
    env = pipeline_env(None, sleepy_repo, PREFECT_HOME=str(tmp_path / "prefect"),
                       **({"GIFT_ZYGOTE": ""} if zygote == "off" else {}))
    pipeline, family = start_sleepy_pipeline(sleepy_repo, env)
    try:
        assert any("prefect" in " ".join(p.cmdline()) and "server" in p.cmdline() for p in family)
        pipeline.kill()
        pipeline.wait()
        assert not none_left(family, 45)
    finally:
        pipeline.kill()
