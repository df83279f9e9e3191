"""Evaluation throughput, this tree against a base commit (default: main), side by side in one run.

Each measurement is a fresh process (as a rollout worker is) on one torch thread, running the pipeline's
evaluate path: `rollout_episodes` on one wave of `--envs` envs over the pipeline's tasks (visual matching),
envs built in the wave, with a random-weight GIFT policy at the pipeline's size (`--family`; episodes run
to the step limit, as failed evaluation episodes do). The base is `git archive`d to a temporary folder and
run from there; base and this tree alternate in ABBA rounds. The figure is env steps per CPU second of the
process (every thread, llvmpipe's included), i.e. per core, with wall-clock steps/s beside it. The records
(success, length per episode) of both trees are compared: equal records mean the same episodes.
`--lp-threads N` adds a run of this tree with LP_NUM_THREADS=N (llvmpipe's render threads).

    python bench/sim_speed.py [--base main] [--benchmarks tabletop metaworld] [--envs 32] [--rounds 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TASKS = {"tabletop": ["pick", "move_near", "drawer", "stack"],
         "metaworld": ["reach-v3", "push-v3", "pick-place-v3", "door-close-v3", "drawer-open-v3", "drawer-close-v3",
                       "button-press-topdown-v3", "window-open-v3", "window-close-v3", "plate-slide-v3"]}

# run in the tree under test (its gift_core on PYTHONPATH); prints one JSON line
CHILD = """
import json, sys, time
import torch
torch.set_num_threads(1)
from gift_core.evaluate import eval_specs, rollout_episodes
from gift_core.policies import make_policy
from gift_core.sim.registry import get_benchmark
from gift_core.sim.rollout import first_observation
benchmark, tasks, envs, family, max_steps = json.loads(sys.argv[1])
specs = eval_specs(benchmark, tasks, ["visual_matching"], -(-envs // len(tasks)), 100000)[:envs]
goals = {s.key: first_observation(s)[0]["image"] for s in specs}
torch.manual_seed(0)
policy = make_policy(family, state_dim=get_benchmark(benchmark).state_dim).with_goal_injection().eval()
rollout_episodes(policy, specs[:1], goals, max_steps=4)
cpu, wall = time.process_time(), time.perf_counter()
results, _ = rollout_episodes(policy, specs, goals, max_steps=max_steps, envs_per_worker=envs)
cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
print(json.dumps({"steps": sum(r.length for r in results), "cpu": cpu, "wall": wall,
                  "records": [[r.key, r.success, r.length] for r in results]}))
"""


def measure(tree: Path, benchmark: str, args, lp_threads: int | None) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    if lp_threads is not None:
        env["LP_NUM_THREADS"] = str(lp_threads)
    config = json.dumps([benchmark, TASKS[benchmark], args.envs, args.family, args.max_steps])
    out = subprocess.run([sys.executable, "-c", CHILD, config], cwd=tree, env=env, capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"{tree}: {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--base", default="main", help="the commit to compare against")
    parser.add_argument("--benchmarks", nargs="+", default=list(TASKS))
    parser.add_argument("--envs", type=int, default=32, help="envs in the wave, as evaluate.envs_per_worker")
    parser.add_argument("--family", default="mini-cogact")
    parser.add_argument("--max-steps", type=int, default=None, help="cut episodes short (default: the step limit)")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--lp-threads", type=int, default=None, help="also run this tree with LP_NUM_THREADS=N")
    args = parser.parse_args()
    base_rev = subprocess.run(["git", "rev-parse", "--short", args.base], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
    with tempfile.TemporaryDirectory(prefix="gift-base-") as folder:
        base = Path(folder)
        archive = subprocess.run(["git", "archive", base_rev], cwd=ROOT, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        paths = {f"base {base_rev}": (base, None), "this tree": (ROOT, None)}
        if args.lp_threads is not None:
            paths[f"this tree, LP_NUM_THREADS={args.lp_threads}"] = (ROOT, args.lp_threads)
        print(f"{args.family}, one torch thread, one wave of {args.envs} envs, {args.rounds} rounds ABBA, "
              f"a fresh process per run")
        for benchmark in args.benchmarks:
            totals = {name: {"steps": 0, "cpu": 0.0, "wall": 0.0} for name in paths}
            records = {}
            for r in range(args.rounds):
                for name in (list(paths) if r % 2 == 0 else list(paths)[::-1]):
                    run = measure(*paths[name][:1], benchmark, args, paths[name][1])
                    for k in ("steps", "cpu", "wall"):
                        totals[name][k] += run[k]
                    records.setdefault(name, run["records"])
            first = totals[f"base {base_rev}"]
            for name, t in totals.items():
                ratio = (t["steps"] / t["cpu"]) / (first["steps"] / first["cpu"])
                same = records[name] == records[f"base {base_rev}"]
                print(f"{benchmark:10s} {name:32s} {t['steps'] / t['cpu']:7.1f} steps/CPU-s  {t['steps'] / t['wall']:7.1f} "
                      f"steps/s wall  x{ratio:.2f}  records equal to base: {same}", flush=True)


if __name__ == "__main__":
    main()
