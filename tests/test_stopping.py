"""Stopping a run: SIGTERM to a stage or to the pipeline leaves no process behind."""

import os
import signal
import subprocess
import sys
import time

import psutil

from policy_data import SMALL

FIELDS = {**SMALL, "state_dim": 7}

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
    script = tmp_path / "stage.py"
    script.write_text(SIGTERM_SCRIPT.format(fields=FIELDS))
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    stage = subprocess.Popen([sys.executable, str(script), str(tmp_path / "policy")], env=env,
                             stdout=subprocess.PIPE, text=True)
    try:
        assert stage.stdout.readline().strip() == "evaluating"
        deadline = time.time() + 120
        workers: list = []
        while len(workers) < 2 and time.time() < deadline:
            workers = [c for c in psutil.Process(stage.pid).children(recursive=True) if "resource_tracker" not in " ".join(c.cmdline())]
            time.sleep(0.5)
        assert len(workers) >= 2, "the rollout workers never started"
        time.sleep(3)   # let them load the policy and start rolling out
        stage.send_signal(signal.SIGTERM)
        assert stage.wait(timeout=60) == 128 + signal.SIGTERM
        gone, alive = psutil.wait_procs(workers, timeout=30)
        assert not alive, f"orphaned rollout workers: {[p.pid for p in alive]}"
    finally:
        if stage.poll() is None:
            stage.kill()


PIPELINE_SCRIPT = """
import sys
from tasks.cli import call_process_group
print("started", flush=True)
sys.exit(call_process_group(["bash", "-c", "sleep 300 & sleep 300 & wait"]))
"""


def test_sigterm_to_the_pipeline_stops_its_whole_process_group(tmp_path):
    script = tmp_path / "pipeline.py"
    script.write_text(PIPELINE_SCRIPT)
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    pipeline = subprocess.Popen([sys.executable, str(script)], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert pipeline.stdout.readline().strip() == "started"
        deadline, sleepers = time.time() + 30, []
        while len(sleepers) < 2 and time.time() < deadline:
            sleepers = [c for c in psutil.Process(pipeline.pid).children(recursive=True) if c.name() == "sleep"]
            time.sleep(0.2)
        assert len(sleepers) == 2
        pipeline.send_signal(signal.SIGTERM)
        pipeline.wait(timeout=30)
        gone, alive = psutil.wait_procs(sleepers, timeout=10)
        assert not alive, f"left running: {[p.pid for p in alive]}"
    finally:
        if pipeline.poll() is None:
            pipeline.kill()
