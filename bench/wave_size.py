"""Lockstep wave size: env-steps per second of `rollout_episodes` at several `envs_per_worker`, side by side in
this process (ABBA rounds, one torch thread, a random-weight GIFT policy, tabletop, visual matching).

    python bench/wave_size.py FAMILY SIZES EPISODES MAX_STEPS     e.g. mini-cogact 8,32 32 30
"""
import time, sys, torch
torch.set_num_threads(1)
from gift_core.evaluate import eval_specs, rollout_episodes
from gift_core.policies import make_policy
from gift_core.sim.rollout import first_observation
args = sys.argv[1:] + ["mini-cogact", "8,32", "32", "30"][len(sys.argv) - 1:]   # defaults for `make bench`
fam, sizes, n, steps = args[0], [int(x) for x in args[1].split(",")], int(args[2]), int(args[3])
specs = eval_specs("tabletop", ["pick", "move_near", "drawer", "stack"], ["visual_matching"], n // 4, 100000)
goals = {s.key: first_observation(s)[0]["image"] for s in specs}
torch.manual_seed(0)
policy = make_policy(fam, state_dim=7).with_goal_injection().eval()
rollout_episodes(policy, specs[:1], goals, max_steps=4)
tot = dict.fromkeys(sizes, 0.0)
for r in range(2):
    for k in (sizes if r % 2 == 0 else sizes[::-1]):
        t = time.perf_counter(); rollout_episodes(policy, specs, goals, max_steps=steps, envs_per_worker=k); tot[k] += time.perf_counter() - t
print(fam, f"{n} episodes x {steps} steps, 2 rounds ABBA; env-steps/s:", {k: round(2 * n * steps / v, 1) for k, v in tot.items()},
      "ratio vs", sizes[0], {k: round(tot[sizes[0]] / v, 2) for k, v in tot.items()}, flush=True)
