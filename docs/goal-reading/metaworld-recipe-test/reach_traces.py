"""Where along the episode does a training run fall behind? Closed loop on Meta-World reach-v3, validation seeds,
GT goals: each policy's hand-to-target distance at fixed steps, the steps to first come within Meta-World's
success radius (0.05), and success, paired by seed across policies.
`python reach_traces.py REPO BACKBONE POLICY[@N] [POLICY[@N] ...]` (REPO: a pipeline repo with models/ and the
validation GT goals, goals/index/gt-42-validation.json); @N executes N actions of each chunk before the next
inference instead of the policy's n_action_steps (a test-time knob)."""
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from gift_core import paths  # noqa: E402
from gift_core.evaluate import eval_specs  # noqa: E402
from gift_core.goals import load_goals  # noqa: E402
from gift_core.policies import load_policy  # noqa: E402
from gift_core.sim.registry import make_env  # noqa: E402

CHECKPOINTS = (10, 20, 40, 80, 150)
repo, backbone, policies = Path(sys.argv[1]), sys.argv[2], sys.argv[3:]
specs = eval_specs("metaworld", ["reach-v3"], ["visual_matching"], 48, 200000)
goals = load_goals(repo / paths.goal_index_path("gt", 42, "validation"), repo / paths.goal_set_cache("gt", 42, "validation"))
traces = {}
for name in policies:
    folder, _, steps = name.partition("@")
    policy = load_policy(repo / paths.policy_dir("metaworld", backbone, folder)).eval()
    if steps:
        policy.config = dataclasses.replace(policy.config, n_action_steps=int(steps))
    traces[name] = []
    for spec in tqdm(specs, desc=name):
        env = make_env(spec.benchmark, spec.task, spec.setting, 128)
        obs, info = env.reset(seed=spec.seed)
        policy.reset_episode(info["instruction"], goals[spec.key], seed=spec.seed)
        distance, done = [], False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            world = env._env   # Meta-World's own env: its success is tcp_center within 0.05 of _target_pos
            distance.append(float(np.linalg.norm(world.tcp_center - world._target_pos)))
            done = terminated or truncated
        env.close()
        traces[name].append({"seed": spec.seed, "success": bool(info["success"]), "distance": distance})
(Path(repo) / f"reach_traces-{backbone}.json").write_text(json.dumps({"backbone": backbone, "traces": traces}))
print(f"{backbone}, reach-v3, validation seeds 200000..200047, GT goals; distance in m (mean over the 48 seeds; an "
      "episode that ended keeps its last distance)")
print("| policy | success | " + " | ".join(f"step {c}" for c in CHECKPOINTS) + " | steps to 0.05 m (reached) |")
print("| --- | --- | " + " | ".join("---" for _ in CHECKPOINTS) + " | --- |")
for name, episodes in traces.items():
    at = [np.mean([e["distance"][min(c, len(e["distance"])) - 1] for e in episodes]) for c in CHECKPOINTS]
    reached = [next(i + 1 for i, d in enumerate(e["distance"]) if d < 0.05) for e in episodes
               if min(e["distance"]) < 0.05]
    print(f"| {name} | {sum(e['success'] for e in episodes)}/48 | " + " | ".join(f"{a:.3f}" for a in at)
          + f" | {np.mean(reached):.1f} ({len(reached)}) |")
