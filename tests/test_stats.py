"""gift_core.stats: Wilson intervals, the paired bootstrap over seeds, and the trial-count arithmetic."""

from __future__ import annotations

import numpy as np
import pytest

from gift_core import stats


@pytest.mark.parametrize("k, n, low, high", [
    (5, 12, 0.1933, 0.6805),      # Wilson score interval, z = 1.96 (e.g. statsmodels proportion_confint)
    (0, 12, 0.0, 0.2425),
    (12, 12, 0.7575, 1.0),
    (50, 100, 0.4038, 0.5962),
    (1, 10, 0.0179, 0.4042),
])
def test_wilson_matches_known_values(k, n, low, high):
    interval = stats.wilson(k, n)
    assert interval.estimate == pytest.approx(k / n)
    assert interval.low == pytest.approx(low, abs=1e-4) and interval.high == pytest.approx(high, abs=1e-4)


def test_wilson_rejects_impossible_counts():
    with pytest.raises(ValueError):
        stats.wilson(3, 2)


def _episodes(outcomes: np.ndarray, setting: str = "visual_matching", offset: int = 100000) -> list[dict]:
    return [{"task": f"t{t}", "setting": setting, "seed": offset + i, "success": bool(outcomes[t, i]), "length": 5}
            for t in range(outcomes.shape[0]) for i in range(outcomes.shape[1])]


def test_paired_outcomes_align_by_seed():
    rng = np.random.default_rng(0)
    a, b = rng.random((2, 4, 10)) < 0.5
    shuffled = _episodes(b)[::-1]                       # record order must not matter
    outcomes = stats.paired_outcomes([_episodes(a), shuffled], "visual_matching", [f"t{t}" for t in range(4)])
    assert outcomes.shape == (2, 4, 10)
    assert (outcomes[0] == a).all() and (outcomes[1] == b).all()
    partial = [e for e in _episodes(b) if e["seed"] < 100005]   # only the common seeds pair
    assert stats.paired_outcomes([_episodes(a), partial], "visual_matching", ["t0"]).shape == (2, 1, 5)
    assert stats.paired_outcomes([_episodes(a), _episodes(b)], "variant_aggregation", ["t0"]) is None


def test_real_ten_point_difference_is_seen_only_with_enough_trials():
    """GIFT 60% vs base 50% on each of 4 tasks (paired outcomes correlated 0.3), ten simulated evaluations:
    at 400 trials per task every interval excludes 0, at 3 trials per task nearly none does."""
    rng = np.random.default_rng(1)
    seen = {}
    for trials in (400, 3):
        intervals = [stats.difference_interval(stats.sample_paired(0.6, 0.5, 0.3, (4, trials), rng), 0, 1,
                                               resamples=2000) for _ in range(10)]
        assert all(i.low <= i.estimate <= i.high for i in intervals)
        seen[trials] = sum(i.excludes_zero() for i in intervals)
    assert seen[400] == 10 and seen[3] <= 2, seen


def test_pairing_by_seed_narrows_the_interval_on_correlated_outcomes():
    rng = np.random.default_rng(2)
    outcomes = stats.sample_paired(0.6, 0.5, 0.7, (4, 48), rng)
    paired = stats.difference_interval(outcomes, 0, 1)
    broken = outcomes.copy()
    broken[1] = rng.permuted(broken[1], axis=1)        # same rates, pairing by seed destroyed
    unpaired = stats.difference_interval(broken, 0, 1)
    assert paired.high - paired.low < 0.75 * (unpaired.high - unpaired.low), (paired, unpaired)


def test_paired_correlation_recovers_the_simulated_rho():
    outcomes = stats.sample_paired(0.6, 0.5, 0.4, (4, 2000), np.random.default_rng(4))
    assert stats.paired_correlation(outcomes, 0, 1) == pytest.approx(0.4, abs=0.05)


def test_bootstrap_is_reproducible_and_covers_the_average():
    rng = np.random.default_rng(3)
    outcomes = (rng.random((3, 4, 24)) < [[[0.2]], [[0.5]], [[0.8]]]).astype(float)
    first, second = stats.average_intervals(outcomes), stats.average_intervals(outcomes)
    assert first == second
    for interval, policy in zip(first, outcomes):
        assert interval.estimate == pytest.approx(policy.mean())
        assert interval.low < interval.estimate < interval.high


def test_trial_count_formula_agrees_with_simulation():
    """At the normal-approximation count for 50% power, the simulated bootstrap sees the effect about half
    the time; at the 80%-power count, about 80% of the time."""
    n50 = stats.trials_needed(0.5, 0.1, 0.3)
    n80 = stats.trials_needed(0.5, 0.1, 0.3, power_z=0.8416)
    assert (n50, n80) == (33, 68)
    assert 0.35 < stats.difference_power(n50, 0.5, 0.1, 0.3, simulations=150, resamples=500) < 0.65
    assert 0.68 < stats.difference_power(n80, 0.5, 0.1, 0.3, simulations=150, resamples=500) < 0.92
