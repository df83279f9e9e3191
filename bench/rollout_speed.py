"""Rollout throughput: today's per-episode path (`rollout`: an env built per episode, every frame rendered,
one policy forward per env) vs the lockstep path (`rollout_episodes`: waves of envs stepped together, one
batched forward per step, envs reused, frames rendered only where the policy reads them).

Both run in this process on one torch thread, on the same seeds, interleaved (ABBA rounds), after a
warm-up, with the pipeline's policy sizes (random weights: the episodes mostly run to the step limit,
as failed evaluation episodes do). Prints episodes per second per path and the ratio; asserts nothing.

    python bench/rollout_speed.py [--families mini-cogact ...] [--episodes 8] [--rounds 2] [--envs 8]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import time  # noqa: E402

import torch  # noqa: E402

from gift_core.evaluate import eval_specs, rollout, rollout_episodes  # noqa: E402
from gift_core.policies import POLICIES, make_policy  # noqa: E402
from gift_core.sim.registry import get_benchmark  # noqa: E402
from gift_core.sim.rollout import first_observation  # noqa: E402

BENCHMARKS = {"tabletop": ["pick", "move_near", "drawer", "stack"],
              "metaworld": ["reach-v3", "button-press-topdown-v3", "drawer-open-v3", "push-v3"]}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--families", nargs="+", default=list(POLICIES))
    parser.add_argument("--benchmarks", nargs="+", default=list(BENCHMARKS))
    parser.add_argument("--episodes", type=int, default=8, help="episodes per path per round")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--envs", type=int, default=8, help="envs per worker (lockstep wave size)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"one torch thread, {args.episodes} episodes x {args.rounds} rounds per path, waves of {args.envs}")
    print(f"{'benchmark':10s} {'family':13s} {'old ep/s':>9s} {'new ep/s':>9s} {'ratio':>6s} {'mean length':>12s}")
    for benchmark in args.benchmarks:
        tasks = BENCHMARKS[benchmark]
        trials = -(-args.episodes * args.rounds // len(tasks))
        specs = eval_specs(benchmark, tasks, ["visual_matching"], trials, 100_000)[:args.episodes * args.rounds]
        goals = {s.key: first_observation(s)[0]["image"] for s in specs}
        for family in args.families:
            torch.manual_seed(0)
            policy = make_policy(family, state_dim=get_benchmark(benchmark).state_dim).with_goal_injection().eval()
            rollout_episodes(policy, specs[:1], goals, max_steps=4)   # warm-up: encoders loaded, first step run
            seconds, lengths = {"old": 0.0, "new": 0.0}, []
            for r in range(args.rounds):
                part = specs[r * args.episodes:(r + 1) * args.episodes]
                for path in (("old", "new") if r % 2 == 0 else ("new", "old")):
                    start = time.perf_counter()
                    if path == "old":
                        lengths += [rollout(policy, s, goals[s.key]).length for s in part]
                    else:
                        rollout_episodes(policy, part, goals, envs_per_worker=args.envs)
                    seconds[path] += time.perf_counter() - start
            n = args.episodes * args.rounds
            old, new = n / seconds["old"], n / seconds["new"]
            print(f"{benchmark:10s} {family:13s} {old:9.2f} {new:9.2f} {new / old:6.2f} {sum(lengths) / n:12.1f}",
                  flush=True)


if __name__ == "__main__":
    main()
