"""Stopping a run: SIGTERM to a stage leaves no process behind (to the pipeline: tests/test_prefect.py)."""

import os
import signal
import subprocess
import sys
import time

import psutil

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
