"""Per-step cost table: CPU ms per env step of the pipeline's evaluate path, split by part, beside the floor
each part could reach.

One lockstep wave (`rollout_episodes`, `--envs` envs over the pipeline's tasks, visual matching, one torch
thread, mini-cogact at the pipeline's size with random weights: episodes run to the step limit as failed
evaluation episodes do). Each part is timed by wrapping the functions that do it, exclusive of the wrapped
calls inside it, in process CPU time (every thread of the process, llvmpipe's render threads included, so a
number is core-milliseconds and holds on a loaded machine):

- physics: `mj_step`, `mj_forward`, `mj_rnePostConstraint`;
- rendering: `mjv_updateScene` and `Renderer.render` (draw and pixel read-back);
- encoder: `encode_images`, `encode_texts` (the wave's frames, goal images and instructions);
- policy: `predict_chunk` (trunk and action head);
- success check: the tabletop family's success function, Meta-World's `evaluate_state` (reward and success);
- observation: the env's `observation()` and Meta-World's `_get_obs` (state vector assembly);
- env build + reset: env construction (model compile) and `reset`, amortised over the steps;
- Python overhead: the rest (the rollout loop, act_batch's queues, the env's action handling).

Floors, each per env step at the same rate of calls: physics = `mj_step` alone in a tight loop from the
same state; rendering = a fresh renderer at the same resolution with every optional render flag off
(shadow, reflection, skybox, fog, haze; face culling kept); encoder and policy = the whole wave's batch in
one call; success check + observation = one vectorised read of the bodies' positions.

    python bench/step_cost.py [--benchmarks tabletop metaworld] [--envs 32] [--max-steps N]
"""

from __future__ import annotations

import argparse
import copy
import os
import time
from collections import defaultdict

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

import gift_core.policies.base as policy_base  # noqa: E402
from gift_core.evaluate import eval_specs, rollout_episodes  # noqa: E402
from gift_core.policies import make_policy  # noqa: E402
from gift_core.sim.registry import get_benchmark, make_env  # noqa: E402
from gift_core.sim.rollout import first_observation  # noqa: E402

TASKS = {"tabletop": ["pick", "move_near", "drawer", "stack"],   # the embedded default's
         "metaworld": ["reach-v3", "push-v3", "pick-place-v3", "door-close-v3", "drawer-open-v3", "drawer-close-v3",
                       "button-press-topdown-v3", "window-open-v3", "window-close-v3", "plate-slide-v3"]}
PARTS = ("physics", "rendering", "encoder", "policy", "success check", "observation", "env build + reset",
         "Python overhead")


class Profiler:
    """Exclusive process-CPU seconds per part, by wrapping functions; calls counted per part."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._stack: list[list] = []   # [part, start, seconds spent in wrapped calls inside]
        self._undo: list = []

    def wrap(self, owner, name: str, part: str) -> None:
        original = owner[name] if isinstance(owner, dict) else getattr(owner, name)
        profiler = self

        def timed(*args, **kwargs):
            start = time.process_time()
            profiler._stack.append([part, start, 0.0])
            try:
                return original(*args, **kwargs)
            finally:
                _, _, inner = profiler._stack.pop()
                spent = time.process_time() - start
                profiler.seconds[part] += spent - inner
                profiler.calls[part] += 1
                if profiler._stack:
                    profiler._stack[-1][2] += spent

        if isinstance(owner, dict):
            owner[name] = timed
            self._undo.append(lambda: owner.__setitem__(name, original))
        else:
            setattr(owner, name, timed)
            self._undo.append(lambda: setattr(owner, name, original))

    def unwrap(self) -> None:
        while self._undo:
            self._undo.pop()()


def instrument(profiler: Profiler, benchmark: str) -> None:
    for name in ("mj_step", "mj_forward", "mj_rnePostConstraint"):
        profiler.wrap(mujoco, name, "physics")
    profiler.wrap(mujoco, "mjv_updateScene", "rendering")
    profiler.wrap(mujoco.Renderer, "render", "rendering")
    profiler.wrap(policy_base, "encode_images", "encoder")
    profiler.wrap(policy_base, "encode_texts", "encoder")
    profiler.wrap(policy_base.MiniVLA, "predict_chunk", "policy")
    if benchmark == "tabletop":
        from gift_core.sim.tabletop import env as tabletop_env
        from gift_core.sim.tabletop import tasks

        for family in list(tasks.SUCCESS):
            profiler.wrap(tasks.SUCCESS, family, "success check")
        env_class, env_module = tabletop_env.TabletopEnv, tabletop_env
    else:
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS
        from metaworld.sawyer_xyz_env import SawyerXYZEnv

        from gift_core.sim import metaworld as mw

        for task in TASKS["metaworld"]:
            profiler.wrap(ALL_V3_ENVIRONMENTS[task], "evaluate_state", "success check")
        profiler.wrap(SawyerXYZEnv, "_get_obs", "observation")
        env_class, env_module = mw.MetaWorldEnv, mw
    profiler.wrap(env_class, "observation", "observation")
    profiler.wrap(env_class, "__init__", "env build + reset")
    profiler.wrap(env_class, "reset", "env build + reset")
    profiler.wrap(env_module, "shared_renderer", "env build + reset")   # a scene's renderer, built on first use


def cpu_seconds_per_call(fn, repeats: int) -> float:
    fn()
    start = time.process_time()
    for _ in range(repeats):
        fn()
    return (time.process_time() - start) / repeats


def floors(benchmark: str, policy, specs, goals, calls: dict[str, int], steps: int, envs: int) -> dict[str, float]:
    """CPU ms per env step each part could reach (see the module docstring)."""
    env = make_env(benchmark, specs[0].task, "visual_matching", 128)
    obs, _ = env.reset(seed=specs[0].seed)
    for _ in range(10):
        obs, *_ = env.step(np.zeros(7, np.float32), render=False)
    if benchmark == "tabletop":
        from gift_core.sim.tabletop.env import SUBSTEPS

        model, data, camera, substeps, post = env.model, env.data, "front", SUBSTEPS, False
    else:
        model, data, camera, substeps, post = env._env.model, env._env.data, "corner2", env._env.frame_skip, True
    work = copy.copy(data)

    def physics():
        mujoco.mj_step(model, work, nstep=substeps)
        if post:
            mujoco.mj_rnePostConstraint(model, work)

    physics_ms = 1000 * cpu_seconds_per_call(physics, 50)
    renderer = mujoco.Renderer(model, 128, 128)
    for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX", "mjRND_FOG", "mjRND_HAZE"):
        renderer.scene.flags[getattr(mujoco.mjtRndFlag, flag)] = False

    def frame():
        renderer.update_scene(data, camera)
        renderer.render()

    render_ms = 1000 * cpu_seconds_per_call(frame, 30)
    renderer.close()
    ids = np.arange(model.nbody)
    read_ms = 1000 * cpu_seconds_per_call(lambda: (data.xpos[ids], data.qpos.copy()), 1000)
    env.close()
    frames = np.stack([goals[s.key] for s in specs[:envs]] * (envs // len(specs[:envs]) or 1))[:envs]
    encode_ms = 1000 * cpu_seconds_per_call(lambda: policy_base.encode_images(frames), 3) / len(frames)
    policy.reset_episodes([f"task {i}" for i in range(len(frames))], list(frames), list(range(len(frames))))
    f_t = policy_base.encode_images(frames)
    state = torch.zeros(len(frames), get_benchmark(benchmark).state_dim)
    text = torch.cat([e["text"] for e in policy._episodes])
    f_g = torch.cat([e["f_g"] for e in policy._episodes])
    predict_ms = 1000 * cpu_seconds_per_call(lambda: policy.predict_chunk(f_t, text, state, f_g), 3) / len(frames)
    images_per_step = calls["encoder"] and (steps / 4 + len(specs)) / steps   # frames per chunk + goal images
    return {"physics": physics_ms, "rendering": render_ms * calls["rendering"] / 2 / steps,
            "encoder": encode_ms * images_per_step, "policy": predict_ms / 4,
            "success check": read_ms, "observation": read_ms}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--benchmarks", nargs="+", default=list(TASKS))
    parser.add_argument("--envs", type=int, default=32, help="envs per wave, as evaluate.envs_per_worker")
    parser.add_argument("--max-steps", type=int, default=None, help="cut episodes short (default: the step limit)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for benchmark in args.benchmarks:
        tasks = TASKS[benchmark]
        specs = eval_specs(benchmark, tasks, ["visual_matching"], -(-args.envs // len(tasks)), 100_000)[:args.envs]
        goals = {s.key: first_observation(s)[0]["image"] for s in specs}
        torch.manual_seed(0)
        policy = make_policy("mini-cogact", state_dim=get_benchmark(benchmark).state_dim).with_goal_injection().eval()
        rollout_episodes(policy, specs[:1], goals, max_steps=4)   # warm-up: encoders loaded, first step run
        profiler = Profiler()
        instrument(profiler, benchmark)
        start, wall = time.process_time(), time.perf_counter()
        try:
            results, _ = rollout_episodes(policy, specs, goals, max_steps=args.max_steps, envs_per_worker=args.envs)
        finally:
            profiler.unwrap()
        total = time.process_time() - start
        wall = time.perf_counter() - wall
        steps = sum(r.length for r in results)
        profiler.seconds["Python overhead"] = total - sum(profiler.seconds.values())
        floor = floors(benchmark, policy, specs, goals, profiler.calls, steps, args.envs)
        print(f"\n{benchmark}: {len(specs)} envs in one wave over {len(tasks)} tasks, {steps} env steps, "
              f"{1000 * total / steps:.2f} CPU ms per step ({steps / total:.0f} steps per CPU second; "
              f"wall {steps / wall:.0f} steps/s)")
        print(f"| part | CPU ms / step | share | floor ms / step |\n| --- | ---: | ---: | ---: |")
        for part in PARTS:
            ms = 1000 * profiler.seconds[part] / steps
            bound = f"{floor[part]:.3f}" if part in floor else "-"
            print(f"| {part} | {ms:.3f} | {100 * profiler.seconds[part] / total:.0f}% | {bound} |")
        print(f"| total | {1000 * total / steps:.3f} | 100% | |", flush=True)


if __name__ == "__main__":
    main()
