"""gift_core.goal_info separates a policy that learned to read its goal from one trained on shuffled goals."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gift_core import goal_info
from gift_core.data.episodes import Episode
from gift_core.encoders import FEATURE_SHAPE, TEXT_DIM
from gift_core.features import FeatureCache
from gift_core.policies import make_policy
from gift_core.train import FrameDataset, fit
from policy_data import SMALL, STATE_DIM

LENGTH = 6


def goal_decides_action(n: int, seed: int) -> tuple[list[Episode], FeatureCache]:
    """Episodes of one task whose action (0.8 * z on every dimension) is set by a latent z = +-1 that only
    the goal frame (the last frame's features) shows; the other frames are noise."""
    rng = np.random.default_rng(seed)
    signal = rng.random(FEATURE_SHAPE).astype(np.float32) * 3
    episodes, frames = [], []
    for i in range(n):
        z = rng.choice([-1.0, 1.0])
        noise = rng.random((LENGTH, *FEATURE_SHAPE)).astype(np.float32) * 2
        noise[-1] = 3 + z * signal
        frames.append(noise)
        actions = np.full((LENGTH, 7), 0.8 * z, np.float32) + 0.02 * rng.normal(size=(LENGTH, 7)).astype(np.float32)
        states = rng.normal(size=(LENGTH, STATE_DIM)).astype(np.float32)
        episodes.append(Episode(np.zeros((LENGTH, 8, 8, 3), np.uint8), states, actions, "pick up the cube", "pick",
                                True, seed=i))
    lengths = torch.full((n,), LENGTH)
    features = FeatureCache(torch.from_numpy(np.concatenate(frames)).half(), torch.arange(n) * LENGTH, lengths,
                            torch.randn(1, TEXT_DIM, generator=torch.Generator().manual_seed(seed)),
                            torch.zeros(n, dtype=torch.long), ["pick up the cube"])
    return episodes, features


def tuned(episodes, features, shuffle_goals: bool, tmp_path):
    """A mini-pi0 GIFT fine-tune (150 steps; injector and action head trained, as in finetune)."""
    torch.manual_seed(0)
    base = make_policy("mini-pi0", **SMALL)
    base.set_normalization(np.concatenate([e.states for e in episodes]), np.concatenate([e.actions for e in episodes]))
    policy = base.with_goal_injection()
    data = FrameDataset(episodes, features, policy.config.chunk_size)
    if shuffle_goals:   # each episode trains with a random other episode's goal: no information about z
        partners = np.random.default_rng(1).permutation(len(episodes)).tolist()
        data.goal_index = goal_info.frame_goals(features, partners)
    fit(policy, policy.freeze_for_finetune(), data, epochs=30, batch_size=32, lr=2e-3,
        out_dir=tmp_path / ("shuffled" if shuffle_goals else "informed"), use_goals=True, checkpoint_every=10**6)
    return policy


@pytest.mark.slow   # two 30-epoch trainings: ~10 s, a twelfth of the fast suite
def test_goal_information_separates_informed_from_shuffled_training(tmp_path):
    train, train_features = goal_decides_action(24, seed=0)
    held_out, held_out_features = goal_decides_action(8, seed=1)
    informed_policy = tuned(train, train_features, False, tmp_path)
    informed = goal_info.goal_information(informed_policy, held_out, held_out_features)
    blind = goal_info.goal_information(tuned(train, train_features, True, tmp_path), held_out, held_out_features)
    assert informed["shuffled_within_task"] and informed["episodes"] == 8 and informed["frames"] == 8 * LENGTH
    assert informed["shuffled"] > 1.3 * informed["true"], informed
    assert informed["no_info"] > 1.3 * informed["true"], informed
    assert abs(blind["shuffled"] / blind["true"] - 1) < 0.15, blind
    # fixed flow noise: the same policy and data give the same numbers
    assert goal_info.goal_information(informed_policy, held_out, held_out_features) == informed


def test_shuffled_partners_stay_within_task():
    assert goal_info.shuffled_partners(["a", "b", "a", "a", "c"]) == [2, 2, 3, 0, 0]


def test_ratio_interval_pairs_episodes_within_task():
    from gift_core.stats import ratio_interval

    rng = np.random.default_rng(0)
    true = rng.uniform(1, 2, 40)
    tasks = ["a"] * 20 + ["b"] * 20
    reads = ratio_interval(1.5 * true + rng.normal(0, 0.05, 40), true, tasks)   # shuffled 1.5x worse
    assert reads.estimate == pytest.approx(1.5, abs=0.03) and 1.4 < reads.low < reads.estimate < reads.high < 1.6
    blind = ratio_interval(true + rng.normal(0, 0.3, 40), true, tasks)
    assert blind.low < 1 < blind.high                    # no goal use: the interval holds 1
    assert ratio_interval(true, true, tasks).low == pytest.approx(1.0)   # the pairing holds in every resample
    with pytest.raises(ValueError, match="differ"):
        ratio_interval(true, true, tasks[:-1])


def test_summary_reports_ratio_intervals_overall_and_per_task():
    owner = torch.tensor([0, 0, 1, 1, 2, 2, 3, 3])
    true = torch.ones(8)
    errors = {"true": true, "shuffled": 2 * true, "no_info": torch.tensor([1.0, 1, 1, 1, 3, 3, 3, 3])}
    tasks = ["a", "a", "b", "b"]
    result = goal_info._summary(errors, {}, owner, tasks, goal_info.shuffled_partners(tasks), "m")
    assert result["shuffled_within_task"] and result["ratios"]["shuffled_over_true"]["estimate"] == pytest.approx(2)
    assert result["per_task"]["a"]["no_info_over_true"]["estimate"] == pytest.approx(1)
    assert result["per_task"]["b"]["no_info_over_true"] == {"estimate": 3.0, "low": 3.0, "high": 3.0}


def test_goal_information_summary_by_task_group():
    from gift_core.report import goal_information_summary

    tasks = ["place_at_goal"] * 2 + ["stack"] * 2 + ["pick"] * 2
    owner = torch.arange(6).repeat_interleave(2)
    shuffled = torch.tensor([3.0, 3, 3, 3, 1.5, 1.5, 1.5, 1.5, 1, 1, 1, 1])
    errors = {"true": torch.ones(12), "shuffled": shuffled, "no_info": torch.ones(12)}
    result = goal_info._summary(errors, {}, owner, tasks, goal_info.shuffled_partners(tasks), "m")
    summary = goal_information_summary(result, "tabletop")
    assert summary["goal_specified"] == {"estimate": 3.0, "low": 3.0, "high": 3.0, "episodes": 2}
    assert summary["goal_dependent"]["estimate"] == 1.5 and summary["all"]["episodes"] == 6
    assert summary["all"]["estimate"] == pytest.approx(11 / 6, abs=1e-4)


def test_on_a_goal_specified_benchmark_every_task_is_goal_specified():
    """On metaworld_goal_hidden only the goal image names the target, so its reach-v3 / push-v3 are #21's
    goal-specified family, not the goal-dependent tasks of visible-target Meta-World."""
    from gift_core.report import goal_information_summary

    tasks = ["reach-v3"] * 2 + ["push-v3"] * 2
    owner = torch.arange(4).repeat_interleave(2)
    errors = {"true": torch.ones(8), "shuffled": torch.full((8,), 2.0), "no_info": torch.ones(8)}
    result = goal_info._summary(errors, {}, owner, tasks, goal_info.shuffled_partners(tasks), "m")
    hidden = goal_information_summary(result, "metaworld_goal_hidden")
    assert set(hidden) == {"all", "goal_specified"} and hidden["goal_specified"]["episodes"] == 4
    assert set(goal_information_summary(result, "metaworld")) == {"all", "goal_dependent"}


def test_mean_ratio_interval_counts_each_task_once():
    """The average over tasks of each task's ratio: a task with long episodes or a benchmark with larger
    errors does not outweigh the others, unlike the frame-weighted ratio_interval."""
    from gift_core.stats import mean_ratio_interval, ratio_interval

    tasks = ["tabletop/stack"] * 4 + ["metaworld/reach-v3"] * 4
    true = np.array([1.0] * 4 + [10.0] * 4)              # reach's errors 10x larger
    shuffled = np.array([2.0] * 4 + [10.0] * 4)           # stack reads its goal (2x), reach does not (1x)
    assert mean_ratio_interval(shuffled, true, tasks).estimate == pytest.approx(1.5)
    assert ratio_interval(shuffled, true, tasks).estimate == pytest.approx(48 / 44)
    noisy = mean_ratio_interval(shuffled + np.linspace(-0.5, 0.5, 8), true, tasks)
    assert noisy.low < noisy.estimate < noisy.high
    with pytest.raises(ValueError, match="strata differ"):
        mean_ratio_interval(shuffled, true, tasks[:-1])


def test_the_goal_dependent_average_spans_benchmarks_and_skips_goal_specified_ones():
    """#21 sets 1.10 on the average over move_near, stack, reach-v3 and push-v3: it pools the visible-target
    benchmarks' goal-dependent tasks and leaves out a goal-specified benchmark and the other tasks."""
    from gift_core.report import goal_dependent_average, goal_dependent_table

    def result(benchmark, tasks, ratio):
        owner = torch.arange(len(tasks)).repeat_interleave(2)
        errors = {"true": torch.ones(2 * len(tasks)), "shuffled": torch.tensor(ratio).repeat_interleave(2),
                  "no_info": torch.ones(2 * len(tasks))}
        out = goal_info._summary(errors, {}, owner, tasks, goal_info.shuffled_partners(tasks), "m")
        return {"benchmark": benchmark, "backbone": "mini-cogact", "policies": {"gift": out}}

    results = [result("tabletop", ["stack", "stack", "pick", "pick"], [2.0, 2.0, 5.0, 5.0]),
               result("metaworld", ["reach-v3", "reach-v3"], [1.0, 1.0]),
               result("metaworld_goal_hidden", ["reach-v3", "reach-v3"], [9.0, 9.0])]
    average = goal_dependent_average(results)["mini-cogact"]["gift"]
    assert average["estimate"] == pytest.approx(1.5) and average["episodes"] == 4
    assert average["tasks"] == ["metaworld/reach-v3", "tabletop/stack"]
    table = goal_dependent_table(goal_dependent_average(results))
    assert table.rows == [["mini-cogact", "gift", "metaworld/reach-v3, tabletop/stack", "1.500 [1.500, 1.500]", "4"]]
    assert goal_dependent_average(results[2:]) == {}
