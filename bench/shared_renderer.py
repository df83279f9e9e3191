"""Rollout waves with one renderer per env (before #14) vs one per scene shared by its envs (now).

The pipeline's evaluate path (`rollout_episodes`: a wave of `--envs` envs in lockstep, built fresh for each
run as a rollout worker builds them) on one torch thread, mini-cogact with random weights (episodes run to
the step limit, as failed evaluation episodes do). "own" gives every env a renderer of its own by keying the
shared-renderer cache by the env's model, which is what each env built before. ABBA rounds, same seeds.
Prints episodes per second per path and the ratio; asserts nothing.

    python bench/shared_renderer.py [--benchmarks tabletop metaworld] [--envs 32] [--rounds 2]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

import gift_core.sim.metaworld as metaworld  # noqa: E402
import gift_core.sim.tabletop.env as tabletop  # noqa: E402
from gift_core.evaluate import eval_specs, rollout_episodes  # noqa: E402
from gift_core.policies import make_policy  # noqa: E402
from gift_core.sim import render  # noqa: E402
from gift_core.sim.registry import get_benchmark  # noqa: E402
from gift_core.sim.rollout import first_observation  # noqa: E402

TASKS = {"tabletop": ["pick", "move_near"], "metaworld": ["reach-v3", "push-v3"]}


@contextlib.contextmanager
def own_renderers():
    """Every env's model gets its own renderer (the cache keyed by the model too, and big enough)."""
    def own(scene, model, size, setup=None):
        return render.shared_renderer((scene, id(model)), model, size, setup)

    saved = tabletop.shared_renderer, metaworld.shared_renderer, render.MAX_SCENES
    tabletop.shared_renderer = metaworld.shared_renderer = own
    render.MAX_SCENES = 10_000
    try:
        yield
    finally:
        tabletop.shared_renderer, metaworld.shared_renderer, render.MAX_SCENES = saved
        render._close_all()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--benchmarks", nargs="+", default=list(TASKS))
    parser.add_argument("--envs", type=int, default=32, help="envs per wave, as evaluate.envs_per_worker")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"one torch thread, waves of {args.envs} envs over {len(TASKS['tabletop'])} tasks, {args.rounds} rounds per path")
    print(f"{'benchmark':10s} {'own ep/s':>9s} {'shared ep/s':>12s} {'ratio':>6s}")
    for benchmark in args.benchmarks:
        tasks = TASKS[benchmark]
        specs = eval_specs(benchmark, tasks, ["visual_matching"], args.envs // len(tasks), 100_000)
        goals = {s.key: first_observation(s)[0]["image"] for s in specs}
        torch.manual_seed(0)
        policy = make_policy("mini-cogact", state_dim=get_benchmark(benchmark).state_dim).with_goal_injection().eval()
        rollout_episodes(policy, specs[:1], goals, max_steps=4)   # warm-up: encoders loaded, first step run
        seconds = {"own": 0.0, "shared": 0.0}
        for r in range(args.rounds):
            for path in (("own", "shared") if r % 2 == 0 else ("shared", "own")):
                render._close_all()   # each run builds its renderers, as a fresh rollout worker does
                start = time.perf_counter()
                with own_renderers() if path == "own" else contextlib.nullcontext():
                    rollout_episodes(policy, specs, goals, envs_per_worker=args.envs)
                seconds[path] += time.perf_counter() - start
        n = len(specs) * args.rounds
        own, shared = n / seconds["own"], n / seconds["shared"]
        print(f"{benchmark:10s} {own:9.2f} {shared:12.2f} {shared / own:6.2f}", flush=True)


if __name__ == "__main__":
    main()
