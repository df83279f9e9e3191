"""GT goal throughput: one expert rollout per goal through `run_expert` (an env built per goal, every frame
rendered) vs `expert_goal_images` (envs shared per task, only the terminal frame rendered). Same specs,
interleaved (ABBA rounds), in this process. Prints goals per second per path and the ratio; asserts nothing.

    python bench/gt_goal_speed.py [--goals 16] [--rounds 2]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import time  # noqa: E402

from gift_core.sim.base import EpisodeSpec  # noqa: E402
from gift_core.sim.rollout import expert_goal_images, run_expert  # noqa: E402

TASKS = {"tabletop": ["pick", "move_near", "drawer", "stack"],
         "metaworld": ["reach-v3", "button-press-topdown-v3", "drawer-open-v3", "push-v3"]}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--goals", type=int, default=16, help="goals per path per round")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    print(f"{'benchmark':10s} {'old goals/s':>11s} {'new goals/s':>11s} {'ratio':>6s}")
    for benchmark, tasks in TASKS.items():
        per_task = -(-args.goals // len(tasks))
        seconds = {"old": 0.0, "new": 0.0}
        for r in range(args.rounds):   # evaluation order: by task, then seed
            specs = [EpisodeSpec(benchmark, task, "visual_matching", 100_000 + r * per_task + i)
                     for task in tasks for i in range(per_task)][:args.goals]
            for path in (("old", "new") if r % 2 == 0 else ("new", "old")):
                start = time.perf_counter()
                if path == "old":
                    [run_expert(s).goal_image for s in specs]
                else:
                    expert_goal_images(specs)
                seconds[path] += time.perf_counter() - start
        n = args.goals * args.rounds
        old, new = n / seconds["old"], n / seconds["new"]
        print(f"{benchmark:10s} {old:11.2f} {new:11.2f} {new / old:6.2f}", flush=True)


if __name__ == "__main__":
    main()
