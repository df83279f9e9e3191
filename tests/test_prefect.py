"""Prefect as a user meets it, on one real local server: the README's deployment command in a fresh shell,
stage flow runs named, tagged and nested under the pipeline's flow run, INFO logs in the UI only."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from prefect import flow, get_client
from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterParentFlowRunId, LogFilter, LogFilterFlowRunId
from prefect.settings import PREFECT_API_URL, temporary_settings

from tasks.prefect_server import drain_workers, free_port, start_server, wait_for_server
from tasks.stage_flows import exported_flow_run
from smoke_repo import copy_checkout

ROOT = Path(__file__).resolve().parent.parent
# one server start, a served deployment and a stage process (torch imports): 50-85 s on 2 busy cores
pytestmark = pytest.mark.slow
README = (ROOT / "README.md").read_text()


@pytest.fixture(scope="module")
def api_url(tmp_path_factory):
    port, home = free_port(), tmp_path_factory.mktemp("prefect")
    with pytest.MonkeyPatch.context() as patch:   # a database of its own, not the clone's .prefect
        patch.setenv("PREFECT_HOME", str(home))
        server = start_server(port, str(home / "server.log"))
    url = f"http://127.0.0.1:{port}/api"
    try:
        wait_for_server(url, process=server)
        with temporary_settings({PREFECT_API_URL: url}):
            yield url
            drain_workers()
    finally:
        server.terminate()
        server.wait(timeout=30)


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
