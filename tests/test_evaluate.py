"""Evaluation on the real tabletop benchmark: specs, closed-loop rollouts, parallel evaluation."""

import numpy as np
import pytest
import torch

from gift_core.encoders import image_encoder, text_encoder
from gift_core.evaluate import eval_specs, evaluate, rollout, rollout_episodes
from gift_core.policies import make_policy
from gift_core.sim.rollout import first_observation, first_observations, run_expert
from policy_data import SMALL

FIELDS = {**SMALL, "state_dim": 7}


def test_eval_specs_cover_settings_tasks_and_trials_with_eval_seeds():
    specs = eval_specs("tabletop", ["pick", "drawer"], ["visual_matching", "variant_aggregation"], 12, 100_000)
    assert len(specs) == 2 * 2 * 12 and len({s.key for s in specs}) == 48
    assert sorted({s.seed for s in specs}) == list(range(100_000, 100_012))
    assert {(s.setting, s.task) for s in specs} == {(a, b) for a in ("visual_matching", "variant_aggregation")
                                                      for b in ("pick", "drawer")}


def test_eval_specs_name_bad_input():
    with pytest.raises(ValueError, match="'sideways'"):
        eval_specs("tabletop", ["pick"], ["sideways"], 12, 0)
    with pytest.raises(ValueError, match="'juggle'"):
        eval_specs("tabletop", ["juggle"], ["visual_matching"], 12, 0)


def test_rollout_is_reproducible_and_encodes_the_goal_once():
    torch.manual_seed(0)
    policy = make_policy("mini-cogact", **FIELDS).with_goal_injection().eval()
    spec = eval_specs("tabletop", ["pick"], ["visual_matching"], 1, 100_000)[0]
    goal = first_observation(spec)[0]["image"]
    calls = []
    hook = image_encoder().register_forward_hook(lambda module, args, out: calls.append(len(args[0])))
    try:
        first = rollout(policy, spec, goal, max_steps=24)
    finally:
        hook.remove()
    assert 0 < first.length <= 24 and first.key == spec.key
    assert len(calls) == 1 + -(-first.length // policy.config.n_action_steps)
    seen = []
    second = rollout(policy, spec, goal, max_steps=24, inspect=lambda env: seen.append(env.unwrapped.steps))
    assert (second.length, second.success) == (first.length, first.success)
    assert seen == [second.length]   # inspect saw the episode's last state, once


@pytest.mark.slow
def test_parallel_evaluation_of_base_and_gift_policies(tmp_path):
    torch.manual_seed(0)
    base = make_policy("mini-openvla", **FIELDS)
    base.save_pretrained(tmp_path / "base")
    base.with_goal_injection().save_pretrained(tmp_path / "gift")
    specs = eval_specs("tabletop", ["pick", "drawer"], ["visual_matching"], 1, 100_000)
    goals = {s.key: run_expert(s).goal_image for s in specs}

    with pytest.raises(KeyError, match="no goal image"):
        evaluate(tmp_path / "gift", specs, {}, workers=1, progress=False)
    results = {name: evaluate(tmp_path / name, specs, goals if name == "gift" else None, workers=2, max_steps=40,
                                  progress=False)
               for name in ("base", "gift")}
    for result in results.values():
        assert set(result["per_task"]["visual_matching"]) == {"pick", "drawer"}
        assert result["episodes"] == 2 and result["step_latency_ms"] > 0
        assert all(0 < r["length"] <= 40 for r in result["records"])
    # at initialisation GIFT acts exactly as its base, so the rollouts coincide
    assert [r["length"] for r in results["base"]["records"]] == [r["length"] for r in results["gift"]["records"]]


class Recorder:
    """Forwards a policy's per-episode (and, with `batched`, lockstep) calls, recording each episode's actions
    by (instruction, seed) and whether the frozen encoders were loaded at every timed reset."""

    def __init__(self, policy, batched: bool = True) -> None:
        self.policy, self.actions, self.keys, self.loaded_at_reset = policy, {}, [], []
        if batched:
            self.reset_episodes, self.act_batch, self.needs_images = self._reset_episodes, self._act_batch, policy.needs_images

    def _start(self, instructions, seeds) -> None:
        self.keys = list(zip(instructions, seeds))
        self.actions.update({key: [] for key in self.keys})
        self.loaded_at_reset.append((image_encoder.cache_info().currsize, text_encoder.cache_info().currsize))

    def reset_episode(self, instruction, goal_image=None, seed=0):
        self._start([instruction], [seed])
        self.policy.reset_episode(instruction, goal_image, seed=seed)

    def act(self, obs):
        action = self.policy.act(obs)
        self.actions[self.keys[0]].append(action)
        return action

    def _reset_episodes(self, instructions, goal_images, seeds):
        self._start(instructions, seeds)
        self.policy.reset_episodes(instructions, goal_images, seeds)

    def _act_batch(self, observations):
        actions = self.policy.act_batch(observations)
        for key, action in zip(self.keys, actions):
            if action is not None:
                self.actions[key].append(action)
        return actions


def goal_policy(family: str, state_dim: int):
    torch.manual_seed(0)
    policy = make_policy(family, **{**SMALL, "state_dim": state_dim}).with_goal_injection().eval()
    torch.nn.init.normal_(policy.injector.zero_conv.weight, std=0.05)   # a goal path that changes the actions
    return policy


def same_actions(first: dict, second: dict, exact: bool, steps: int | None = None) -> bool:
    close = np.array_equal if exact else (lambda a, b: np.allclose(a, b, rtol=0, atol=1e-5))
    return first.keys() == second.keys() and all(
        close(np.stack(first[key][:steps]), np.stack(second[key][:steps])) for key in first)


@pytest.mark.parametrize("family", ["mini-openvla", "mini-cogact", "mini-pi0"])
def test_lockstep_rollouts_equal_one_episode_at_a_time(family):
    """Same seeds, same success and length per episode: lockstep waves of 3 envs (reused across waves,
    frames skipped where unread, one noise generator per episode) vs the per-episode path. The actions of
    greedy mini-openvla match bit for bit; the sampled heads' first chunk within float rounding of a
    batched matmul (later steps of these random-weight policies then drift apart chaotically). Without
    the batched methods (the per-env fallback: reused envs, skipped frames) every action matches exactly."""
    specs = eval_specs("tabletop", ["pick", "drawer"], ["visual_matching"], 2, 100_000)
    goals = {s.key: first_observation(s)[0]["image"] for s in specs}
    old = Recorder(goal_policy(family, 7))
    records = [(r.key, r.success, r.length) for r in (rollout(old, s, goals[s.key], max_steps=24) for s in specs)]
    new = Recorder(goal_policy(family, 7))
    results, _ = rollout_episodes(new, specs, goals, max_steps=24, envs_per_worker=3)
    assert [(r.key, r.success, r.length) for r in results] == records
    assert same_actions(old.actions, new.actions, exact=family == "mini-openvla",
                        steps=None if family == "mini-openvla" else 4)
    if family == "mini-cogact":
        fallback = Recorder(goal_policy(family, 7), batched=False)
        results, _ = rollout_episodes(fallback, specs, goals, max_steps=24, envs_per_worker=3)
        assert [(r.key, r.success, r.length) for r in results] == records
        assert same_actions(old.actions, fallback.actions, exact=True)


def test_lockstep_metaworld_rollouts_equal_one_episode_at_a_time():
    specs = eval_specs("metaworld", ["reach-v3"], ["visual_matching"], 2, 100_000)
    old, new = Recorder(goal_policy("mini-cogact", 8)), Recorder(goal_policy("mini-cogact", 8))
    goals = {s.key: first_observation(s)[0]["image"] for s in specs}
    records = [rollout(old, s, goals[s.key], max_steps=12) for s in specs]
    results, _ = rollout_episodes(new, specs, goals, max_steps=12, envs_per_worker=2)
    assert [(r.success, r.length) for r in results] == [(r.success, r.length) for r in records]
    assert same_actions(old.actions, new.actions, exact=False, steps=4)


def test_encoders_load_before_timing_for_base_and_gift():
    """The warm-up loads the frozen encoders (and runs one step) before any timed call, base and GIFT alike."""
    spec = eval_specs("tabletop", ["pick"], ["visual_matching"], 1, 100_000)[0]
    goal = first_observation(spec)[0]["image"]
    base = make_policy("mini-openvla", **FIELDS).eval()
    for policy, goals in ((base, None), (base.with_goal_injection().eval(), {spec.key: goal})):
        image_encoder.cache_clear(), text_encoder.cache_clear()
        recorder = Recorder(policy)
        (result,), warmup = rollout_episodes(recorder, [spec], goals, max_steps=8)
        assert recorder.loaded_at_reset == [(0, 0), (1, 1)]   # warm-up found nothing loaded; the timed reset did
        assert warmup > 0 and result.length == 8


def test_first_observations_of_reused_envs_equal_fresh_ones():
    specs = [s for setting in ("visual_matching", "variant_aggregation")
             for s in eval_specs("tabletop", ["pick", "stack"], [setting], 2, 100_000)]
    for spec, (obs, info) in zip(specs, first_observations(specs)):
        fresh_obs, fresh_info = first_observation(spec)
        assert np.array_equal(obs["image"], fresh_obs["image"]) and np.array_equal(obs["state"], fresh_obs["state"])
        assert info["instruction"] == fresh_info["instruction"]


POOL_SCRIPT = '''
import sys
from tqdm import tqdm
from gift_core.evaluate import worker_pool

def job(n):   # a progress bar, as the rollout workers draw: tqdm's lock is a semaphore
    return sum(1 for _ in tqdm(range(n), file=sys.stderr, leave=False))

if __name__ == "__main__":
    with worker_pool(2, preload=["tqdm"]) as pool:
        print(sorted(pool.imap_unordered(job, [3, 4])))
'''


def test_evaluation_workers_exit_without_leaking_semaphores(tmp_path):
    """The workers finish and exit when the work is done: a terminated worker left its progress bar's semaphore to
    the resource tracker, which warned `leaked semaphore objects` after 7 of 8 runs (tried by hand)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    script = tmp_path / "pool.py"
    script.write_text(POOL_SCRIPT)
    root = Path(__file__).resolve().parent.parent
    for _ in range(6):
        done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True,
                              timeout=120, env={**os.environ, "PYTHONPATH": str(root)})
        assert done.returncode == 0, done.stderr
        assert done.stdout.strip() == "[3, 4]"
        assert "leaked semaphore" not in done.stderr, done.stderr
