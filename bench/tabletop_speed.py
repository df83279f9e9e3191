"""Tabletop benchmark speed: rendered control steps/s (128x128 front camera) next to physics-only steps/s.

Runs the scripted expert on a few seeds per family and setting, once through `env.step` (physics,
success check and rendering) and once through `env.simulate` (physics and success check only),
on one rendering thread (LP_NUM_THREADS=1 unless set). Prints the ratio; asserts nothing.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "1")

import time  # noqa: E402

from gift_core.sim.base import SETTINGS  # noqa: E402
from gift_core.sim.tabletop import TabletopBenchmark  # noqa: E402

SEEDS = range(3)


def steps_per_second(bench: TabletopBenchmark, family: str, setting: str, render: bool) -> float:
    env = bench.make_env(family, setting)
    try:
        steps, elapsed = 0, 0.0
        for seed in SEEDS:
            obs, _ = env.reset(seed=seed)
            expert = bench.expert(env)
            done = False
            while not done:
                action = expert(obs)
                start = time.perf_counter()
                if render:
                    obs, _, terminated, truncated, _ = env.step(action)
                    done = terminated or truncated
                else:
                    done = env.simulate(action) or env.steps >= env.max_episode_steps
                elapsed += time.perf_counter() - start
                steps += 1
        return steps / elapsed
    finally:
        env.close()


def main() -> None:
    bench = TabletopBenchmark()
    print(f"LP_NUM_THREADS={os.environ['LP_NUM_THREADS']}, 128x128, expert actions, {len(SEEDS)} seeds each")
    print(f"{'family':15s} {'setting':20s} {'rendered/s':>11s} {'physics/s':>10s} {'ratio':>6s}")
    totals = {True: [], False: []}
    for setting in SETTINGS:
        for family in bench.task_names():
            rendered = steps_per_second(bench, family, setting, render=True)
            physics = steps_per_second(bench, family, setting, render=False)
            totals[True].append(rendered); totals[False].append(physics)
            print(f"{family:15s} {setting:20s} {rendered:11.0f} {physics:10.0f} {rendered / physics:6.2f}")
    rendered, physics = (sum(v) / len(v) for v in (totals[True], totals[False]))
    print(f"{'mean':36s} {rendered:11.0f} {physics:10.0f} {rendered / physics:6.2f}")


if __name__ == "__main__":
    main()
