"""Evaluation on the real tabletop benchmark: specs, closed-loop rollouts, parallel evaluation."""

import pytest
import torch

from gift_core.encoders import image_encoder
from gift_core.evaluate import eval_specs, evaluate, rollout
from gift_core.policies import make_policy
from gift_core.sim.rollout import first_observation, run_expert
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
    second = rollout(policy, spec, goal, max_steps=24)
    assert (second.length, second.success) == (first.length, first.success)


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
