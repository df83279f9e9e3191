"""The stage zygote (tasks/zygote.py): a stage run through it acts as the same command run in a process of its own."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from smoke_repo import copy_checkout, make_smoke_repo, register_stage, run
from tasks.zygote import start_zygote

pytestmark = pytest.mark.slow   # the zygote's preload (torch, lerobot, diffusers, ...) costs ~12 s before its first fork


def cpu_seconds_of(command: list[str], repo: Path, env: dict, **options) -> tuple[subprocess.CompletedProcess, float]:
    """Run command; returns its result and the CPU seconds the process itself used (not a zygote child's)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = subprocess.run(command, cwd=repo, env=env, capture_output=True, text=True, timeout=300, **options)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return result, after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime


@pytest.fixture(scope="module")
def zygote(tmp_path_factory):
    """A copy of the checkout and a zygote serving it, as `gift pipeline` starts one."""
    repo = tmp_path_factory.mktemp("zygote") / "repo"
    repo.mkdir()
    copy_checkout(repo)
    env = {**os.environ, "PYTHONPATH": str(repo), "PREFECT_HOME": str(repo / ".prefect")}
    env.pop("PREFECT_API_URL", None)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env["PATH"]
    socket_path = str(repo.parent / "zygote.sock")
    process = start_zygote(socket_path, cwd=repo, env=env, stderr=subprocess.PIPE, text=True)
    yield {"repo": repo, "env": env, "zygote_env": {**env, "GIFT_ZYGOTE": socket_path}, "process": process}
    process.terminate()
    assert "stage process(es) started with torch & co. already imported" in process.communicate(timeout=30)[1]


CLI = [sys.executable, "-m", "tasks.cli"]


def test_a_command_gives_the_same_output_and_exit_code_as_in_process(zygote):
    repo = zygote["repo"]
    for arguments in (["info"], ["run-stage", "nosuch"]):
        alone, _ = cpu_seconds_of(CLI + arguments, repo, zygote["env"])
        forked, client_cpu = cpu_seconds_of(CLI + arguments, repo, zygote["zygote_env"])
        assert (forked.returncode, forked.stdout) == (alone.returncode, alone.stdout), forked.stderr
        assert forked.stderr == alone.stderr
        assert client_cpu < 0.5, client_cpu   # the client imported nothing heavy: the zygote's child ran it
    assert alone.returncode == 2 and "unknown stage 'nosuch'" in alone.stderr


def test_an_edited_project_module_is_not_stale(zygote):
    repo, env = zygote["repo"], zygote["zygote_env"]
    assert run(CLI + ["run-stage", "fresh"], repo, env, check=False).returncode == 2   # not a stage yet
    register_stage(repo, "fresh", "def fresh(params, **options):\n    return 'version 1'\n")
    assert '"version 1"' in run(CLI + ["run-stage", "fresh"], repo, env).stdout
    register_stage(repo, "fresh", "def fresh(params, **options):\n    return 'version 2'\n")
    result, client_cpu = cpu_seconds_of(CLI + ["run-stage", "fresh"], repo, env)
    assert '"version 2"' in result.stdout and client_cpu < 0.5, (result.stdout, client_cpu)


def test_a_different_import_time_environment_or_no_zygote_runs_in_process(zygote):
    repo = zygote["repo"]
    for env, note in (({**zygote["zygote_env"], "MUJOCO_GL": "osmesa"}, "environment differs: MUJOCO_GL"),
                      ({**zygote["zygote_env"], "GIFT_ZYGOTE": str(repo / "no-such-socket")}, None),
                      ({**zygote["zygote_env"], "GIFT_ZYGOTE": ""}, None)):
        result = run(CLI + ["run-stage", "nosuch"], repo, env, check=False)
        assert result.returncode == 2 and "unknown stage 'nosuch'" in result.stderr
        assert (note in result.stderr) if note else ("zygote" not in result.stderr), result.stderr


NUMBERS = """import torch
from gift_core.encoders import FEATURE_SHAPE, TEXT_DIM
from gift_core.policies import make_policy

def numbers(params, **options):   # an unseeded draw, then a few seeded training steps of a GIFT policy
    unseeded = torch.rand(4).tolist()
    torch.manual_seed(params.seed)
    policy = make_policy("mini-cogact", state_dim=8, dim=32, depth=1, heads=2).with_goal_injection(
        True, "cross_attn", True)
    g = torch.Generator().manual_seed(1)
    batch = {"f_t": torch.rand(4, *FEATURE_SHAPE, generator=g), "f_g": torch.rand(4, *FEATURE_SHAPE, generator=g),
             "text": torch.randn(4, TEXT_DIM, generator=g), "state": torch.randn(4, 8, generator=g),
             "actions": torch.randn(4, policy.config.chunk_size, 7, generator=g)}
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    losses = []
    for _ in range(3):
        loss = policy.compute_loss(batch, torch.Generator().manual_seed(2))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    return {"losses": losses, "weights": sum(p.double().sum().item() for p in policy.parameters()),
            "unseeded": unseeded}
"""


def stage_result(result: subprocess.CompletedProcess) -> dict:
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads(result.stdout[result.stdout.index("{"):])


def test_a_numeric_stage_result_is_the_same_in_and_out_of_the_zygote(zygote):
    """Seeded numbers are bit-identical to a process of its own; unseeded torch draws differ between two
    forked stages, as between two processes (every child used to start from the zygote's one torch state)."""
    repo = zygote["repo"]
    register_stage(repo, "numbers", NUMBERS)
    alone = stage_result(run(CLI + ["run-stage", "numbers"], repo, zygote["env"], check=False))
    forked = [stage_result(cpu_seconds_of(CLI + ["run-stage", "numbers"], repo, zygote["zygote_env"])[0])
              for _ in range(2)]
    for result in forked:
        assert (result["losses"], result["weights"]) == (alone["losses"], alone["weights"])
    assert alone["losses"][-1] < alone["losses"][0]   # it trained
    assert forked[0]["unseeded"] != forked[1]["unseeded"]


PROBE = """import os, subprocess, time
from pathlib import Path

def probe(params, **options):   # a stage with a worker process, that runs until it is stopped
    worker = subprocess.Popen(["sleep", "120"])
    Path("probe.pids").write_text(f"{os.getpid()} {worker.pid}")
    time.sleep(120)
"""


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except (FileNotFoundError, ProcessLookupError):   # gone before the open, or reaped between open and read
        return False


def start_probe(zygote) -> tuple[subprocess.Popen, list[int]]:
    repo = zygote["repo"]
    register_stage(repo, "probe", PROBE)
    (repo / "probe.pids").unlink(missing_ok=True)
    client = subprocess.Popen(CLI + ["run-stage", "probe"], cwd=repo, env=zygote["zygote_env"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120   # a fresh zygote preloads first
    while not (repo / "probe.pids").exists() and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.1)
    pids = [int(pid) for pid in (repo / "probe.pids").read_text().split()]
    assert client.pid not in pids and all(map(alive, pids))   # the stage runs in the zygote's child
    return client, pids


def gone_within(pids: list[int], seconds: float) -> bool:
    deadline = time.time() + seconds
    while any(map(alive, pids)) and time.time() < deadline:
        time.sleep(0.05)
    return not any(map(alive, pids))


def test_sigkill_of_the_client_kills_the_stage_and_its_workers(zygote):
    """As tests/test_kill.py kills `dvc repro`'s group: nothing of the stage may keep running."""
    client, pids = start_probe(zygote)
    os.killpg(client.pid, signal.SIGKILL)
    client.wait()
    assert gone_within(pids, 2.0), [Path(f"/proc/{pid}/cmdline").read_bytes() for pid in pids if alive(pid)]


def test_the_zygote_killed_kills_its_children_and_their_workers(zygote, tmp_path):
    """A zygote of its own (the fixture's serves the other tests), SIGKILLed while a stage runs in its child:
    the child (a parent-pid watch) and the child's worker are gone within 3 s."""
    socket_path = str(tmp_path / "zygote.sock")
    process = start_zygote(socket_path, cwd=zygote["repo"], env=zygote["env"], stderr=subprocess.DEVNULL)
    try:
        client, pids = start_probe({**zygote, "zygote_env": {**zygote["zygote_env"], "GIFT_ZYGOTE": socket_path}})
        process.kill()
        process.wait()
        assert gone_within(pids, 3.0), [Path(f"/proc/{pid}/cmdline").read_bytes() for pid in pids if alive(pid)]
        assert client.wait(timeout=10) != 0   # it lost its stage
    finally:
        process.kill()


def test_sigterm_to_the_client_reaches_the_stage_group_and_its_exit_code_comes_back(zygote):
    client, pids = start_probe(zygote)
    client.send_signal(signal.SIGTERM)
    assert client.wait(timeout=30) == 128 + signal.SIGTERM   # tasks.cli's SIGTERM handler: exit 143
    assert gone_within(pids, 2.0)


@pytest.mark.slow   # 58 s of CPU (260 s wall at load 7 on 2 cores): a Prefect server, the preload, two stages
def test_pipeline_runs_its_stages_in_the_zygote(prefect_api, tmp_path):
    repo = tmp_path / "repo"
    env = {**make_smoke_repo(repo), "PREFECT_API_URL": prefect_api}   # the session's server: no start of its own
    env.pop("GIFT_ZYGOTE", None)
    result = run(CLI + ["pipeline", "split@tabletop"], repo, env, timeout=600)
    assert result.stdout.count("Running stage") == 2, result.stdout   # make_dataset@tabletop, split@tabletop
    assert "zygote: 2 stage process(es) started with torch & co. already imported\n" in result.stderr, \
        result.stderr[-3000:]
    assert (repo / "metrics" / "split" / "tabletop.json").exists()
    assert "Running stage" not in run(["dvc", "repro", "split@tabletop"], repo, env).stdout
    again = run(CLI + ["pipeline", "split@tabletop"], repo, env, timeout=600)   # nothing stale: no zygote started
    assert "Running stage" not in again.stdout and "zygote:" not in again.stderr, again.stderr[-3000:]
