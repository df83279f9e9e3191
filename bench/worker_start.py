"""Rollout worker start: spawned interpreters vs forks of a preloaded forkserver (gift_core.evaluate.WORKER_START).

An evaluate stage runs its episodes in `evaluate.workers` worker processes; a spawned worker imports torch,
MuJoCo and the policies itself, a forkserver imports them once per stage process. Each measurement is one fresh
process, as a stage is: a tiny mini-cogact policy, 2 tabletop episodes, 2 workers; spawn and forkserver
alternate (ABBA). Prints wall and CPU seconds (the process, its children and the forkserver's) per start method,
their ratio, and whether the episode records are identical. Asserts nothing.

    python bench/worker_start.py [--rounds 2]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

ONE_STAGE = r"""
import json, resource, sys, time
sys.path[:0] = [{root!r}, {tests!r}]
started = time.perf_counter()
import torch
from gift_core import evaluate as rollouts
from gift_core.evaluate import eval_specs, evaluate
from gift_core.policies import make_policy
from policy_data import SMALL
rollouts.WORKER_START = {method!r}
torch.manual_seed(0)
make_policy("mini-cogact", **{{**SMALL, "state_dim": 7}}).save_pretrained({policy!r})
specs = eval_specs("tabletop", ["pick", "drawer"], ["visual_matching"], 1, 100_000)
result = evaluate({policy!r}, specs, None, workers=2, max_steps=40, progress=False)
import psutil
usage = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
cpu = sum(u.ru_utime + u.ru_stime for u in usage)   # this process and its reaped children (spawned workers)
for alive in psutil.Process().children():   # the forkserver, with the workers it forked and reaped
    t = alive.cpu_times()
    cpu += t.user + t.system + t.children_user + t.children_system
print(json.dumps({{"wall": time.perf_counter() - started, "cpu": cpu,
                  "records": [(r["key"], r["success"], r["length"]) for r in result["records"]]}}))
"""


def one_stage(method: str, policy: Path) -> dict:
    code = ONE_STAGE.format(root=str(ROOT), tests=str(ROOT / "tests"), method=method, policy=str(policy))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    runs = {"spawn": [], "forkserver": []}
    with tempfile.TemporaryDirectory() as work:
        for round_index in range(args.rounds):
            order = ("spawn", "forkserver") if round_index % 2 == 0 else ("forkserver", "spawn")   # ABBA
            for method in order:
                runs[method].append(one_stage(method, Path(work) / "policy"))
    for method, results in runs.items():
        print(f"{method:10s} wall {statistics.median(r['wall'] for r in results):6.1f} s   "
              f"cpu {statistics.median(r['cpu'] for r in results):6.1f} s   (median of {len(results)})")
    ratio = {key: statistics.median(r[key] for r in runs["forkserver"]) / statistics.median(r[key] for r in runs["spawn"])
             for key in ("wall", "cpu")}
    print(f"forkserver / spawn: wall {ratio['wall']:.2f}, cpu {ratio['cpu']:.2f}")
    records = [r["records"] for results in runs.values() for r in results]
    print("episode records identical across start methods and runs:", all(r == records[0] for r in records))


if __name__ == "__main__":
    main()
