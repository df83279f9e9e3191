"""Fixed-seed fingerprints of expert episodes (frames, states, success), captured from main before the
simulator speed-ups of issue #24 and kept in tests/data/sim_reference.json: the optimised envs must give
the same bytes (tests/test_sim_reference.py).

Every case rolls the benchmark's expert from one seed, with `step(render=False)` on three steps of four and
`step()` on the fourth (as a lockstep rollout renders only where the policy reads), and hashes (sha256) the
frames, the states, the rewards (to 10 decimals), the per-step success and the privileged state the expert and success read (tabletop: qpos;
Meta-World: its 39-D observation). Regenerate (only where the physics changed on purpose, and say so):

    python tests/sim_reference.py
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from gift_core.sim.registry import get_benchmark, make_env

PATH = Path(__file__).parent / "data" / "sim_reference.json"
SEED = 7
REWARD_DECIMALS = 10   # door-close and window-close rewards: 1 ulp apart on an AVX512 and an AVX2 CPU
CASES = ([("tabletop", family, setting) for family in ("pick", "move_near", "drawer", "put_in_drawer", "stack",
                                                        "put_on", "put_in_basket")
          for setting in ("visual_matching", "variant_aggregation")]
         + [("metaworld", task, "visual_matching") for task in get_benchmark("metaworld").task_names()]
         + [("metaworld", "push-v3", "variant_aggregation")])


def fingerprint(benchmark: str, task: str, setting: str, seed: int = SEED, size: int = 128) -> dict:
    env = make_env(benchmark, task, setting, size)
    try:
        obs, _ = env.reset(seed=seed)
        expert = get_benchmark(benchmark).expert(env)
        digests = {name: hashlib.sha256() for name in ("frames", "states", "rewards", "privileged")}
        digests["frames"].update(obs["image"].tobytes())
        successes, done, step = [], False, 0
        while not done:
            render = step % 4 == 3
            obs, reward, terminated, truncated, info = env.step(expert(obs), render=render)
            step += 1
            if render:
                digests["frames"].update(obs["image"].tobytes())
            digests["states"].update(obs["state"].tobytes())
            # Meta-World's reads its contact test; rounded, as numpy's AVX512 and AVX2 math differ by an ulp
            digests["rewards"].update(np.float64(round(float(reward), REWARD_DECIMALS)).tobytes())
            privileged = env.data.qpos if benchmark == "tabletop" else env.raw_obs
            digests["privileged"].update(np.ascontiguousarray(privileged).tobytes())
            successes.append(bool(info["success"]))
            done = terminated or truncated
        digests["frames"].update(env.observation()["image"].tobytes())
        return {"steps": step, "success": successes[-1],
                "success_steps": [i for i, s in enumerate(successes) if s],
                **{name: d.hexdigest() for name, d in digests.items()}}
    finally:
        env.close()


def key(benchmark: str, task: str, setting: str) -> str:
    return f"{benchmark}/{task}/{setting}/{SEED}"


if __name__ == "__main__":
    from gift_core.atomic import write_file

    PATH.parent.mkdir(exist_ok=True)
    reference = {key(*case): fingerprint(*case) for case in CASES}
    write_file(PATH, json.dumps(reference, indent=1) + "\n")
    print(f"wrote {len(reference)} fingerprints to {PATH}")
