"""Stopping a run: SIGTERM to a stage leaves no process behind, a stage whose Prefect server goes fails within a
bounded time, a terminated pytest leaves no fixture server (SIGTERM / SIGKILL to the pipeline: tests/test_prefect.py)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from policy_data import SMALL

FIELDS = {**SMALL, "state_dim": 7}


def start_script(path, text: str, *args: str) -> subprocess.Popen:
    path.write_text(text)
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    return subprocess.Popen([sys.executable, str(path), *args], env=env, stdout=subprocess.PIPE, text=True)


def wait_for_children(pid: int, wanted, count: int, timeout: float) -> list[psutil.Process]:
    """The descendants of `pid` that `wanted` accepts, once there are `count` of them (or at the timeout)."""
    deadline, found = time.time() + timeout, []
    while len(found) < count and time.time() < deadline:
        found = [c for c in psutil.Process(pid).children(recursive=True) if wanted(c)]
        time.sleep(0.2)
    return found

SIGTERM_SCRIPT = """
import sys, torch
from tasks.cli import _exit_on_sigterm
from gift_core.evaluate import eval_specs, evaluate
from gift_core.policies import make_policy
_exit_on_sigterm()
torch.manual_seed(0)
make_policy("mini-openvla", **{fields!r}).eval().save_pretrained(sys.argv[1])
print("evaluating", flush=True)
evaluate(sys.argv[1], eval_specs("tabletop", ["pick"], ["visual_matching"], 40, 100_000), workers=2, progress=False)
"""


@pytest.mark.slow   # spawns rollout workers, ~7 s (make test-fast stays under 2 min)
def test_sigterm_tears_the_rollout_workers_down(tmp_path):
    """A stage stopped by SIGTERM exits through its exit handlers (status 143) and leaves no rollout worker."""
    stage = start_script(tmp_path / "stage.py", SIGTERM_SCRIPT.format(fields=FIELDS), str(tmp_path / "policy"))
    try:
        assert stage.stdout.readline().strip() == "evaluating"
        workers = wait_for_children(stage.pid, lambda c: "resource_tracker" not in " ".join(c.cmdline()), 2, 120)
        assert len(workers) >= 2, "the rollout workers never started"
        time.sleep(3)   # let them load the policy and start rolling out
        stage.send_signal(signal.SIGTERM)
        assert stage.wait(timeout=60) == 128 + signal.SIGTERM
        gone, alive = psutil.wait_procs(workers, timeout=30)
        assert not alive, f"orphaned rollout workers: {[p.pid for p in alive]}"
    finally:
        if stage.poll() is None:
            stage.kill()


SERVER_GONE_SCRIPT = """
import sys, time
from pathlib import Path
from tasks.cli import _exit_on_sigterm
from tasks.stage_flows import run_stage_flow
_exit_on_sigterm()
def body():
    Path(sys.argv[1]).write_text("running")
    time.sleep(300)
run_stage_flow("sleepy", {"seed": 1}, body)
"""


@pytest.mark.slow   # a Prefect server start, then up to 40 s
def test_a_stage_whose_prefect_server_disappears_fails_naming_it(tmp_path):
    """The server killed under a running stage flow: the stage exits non-zero within 40 s (3 health checks 5 s
    apart, then 10 s for its exit handlers), naming the server; without the watch it took 315 s here."""
    from tasks.prefect_server import free_port, start_server, wait_for_server

    port = free_port()
    api_url = f"http://127.0.0.1:{port}/api"
    server = start_server(port, str(tmp_path / "server.log"))
    try:
        wait_for_server(api_url, process=server)
        (tmp_path / "stage.py").write_text(SERVER_GONE_SCRIPT)
        env = {**os.environ, "PYTHONPATH": os.getcwd(), "PREFECT_API_URL": api_url,
               "PREFECT_HOME": str(tmp_path / "prefect"), "PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL": "WARNING"}
        stage = subprocess.Popen([sys.executable, str(tmp_path / "stage.py"), str(tmp_path / "running")], env=env,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        deadline = time.time() + 120
        while not (tmp_path / "running").exists() and time.time() < deadline and stage.poll() is None:
            time.sleep(0.2)
        assert (tmp_path / "running").exists(), stage.communicate()[1][-3000:]
    finally:
        server.kill()
        server.wait()
    try:
        started = time.time()
        stderr = stage.communicate(timeout=40)[1]
        assert stage.returncode != 0 and time.time() - started < 40
        assert f"the Prefect server at {api_url} stopped answering" in stderr, stderr[-3000:]
    finally:
        stage.kill()


PYTEST_INNER = """
import subprocess, sys, pytest
from pathlib import Path
from tasks.prefect_server import free_port, start_server, wait_for_server

@pytest.fixture
def server():
    port = free_port()
    process = start_server(port)
    wait_for_server(f"http://127.0.0.1:{port}/api", process=process)
    yield process
    process.terminate()
    process.wait(timeout=60)

def test_runs_until_stopped(server):
    Path(PIDS).write_text(str(server.pid))
    subprocess.run(["sleep", "300"])   # as the smoke fixture runs `gift pipeline`
"""


@pytest.mark.slow   # a Prefect server start in an inner pytest
def test_sigterm_to_pytest_tears_the_fixture_server_and_stages_down(tmp_path):
    """SIGTERM to pytest (as `timeout` sends) runs the fixtures' teardown (tests/conftest.py): within 40 s
    neither the fixture's Prefect server nor the test's stage process is left."""
    pids = tmp_path / "pids"
    (tmp_path / "test_inner.py").write_text(f"PIDS = {str(pids)!r}\n" + PYTEST_INNER)
    tests = Path(__file__).resolve().parent
    env = {**os.environ, "PYTHONPATH": f"{tests.parent}{os.pathsep}{tests}"}
    inner = subprocess.Popen([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "conftest",
                              str(tmp_path / "test_inner.py")], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.time() + 120
        while not pids.exists() and time.time() < deadline and inner.poll() is None:
            time.sleep(0.2)
        assert pids.exists(), inner.communicate()[0][-3000:]
        stages = wait_for_children(inner.pid, lambda c: c.name() == "sleep", 1, 30)
        processes = [psutil.Process(int(pids.read_text())), *stages]
        assert len(processes) == 2
        inner.send_signal(signal.SIGTERM)
        inner.wait(timeout=60)
        gone, alive = psutil.wait_procs(processes, timeout=40)
        assert not alive, f"left running: {[p.cmdline() for p in alive]}"
    finally:
        inner.kill()
