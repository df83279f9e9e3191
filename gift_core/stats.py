"""Uncertainty for success rates: Wilson intervals per task, paired bootstrap over seeds for averages.

Every policy is evaluated on the same seeds (trial i of every task and setting has seed seed_offset + i),
so the episodes of two policies pair by (setting, task, seed). Averages are means over tasks; their
bootstrap resamples the seeds of each task independently (stratified by task) and applies the same
resample to every policy, so a difference keeps the pairing. The bootstrap generator has a fixed seed:
a report rebuilt from the same metrics prints the same intervals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

Z95 = 1.959963984540054
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0


@dataclass(frozen=True)
class Interval:
    estimate: float
    low: float
    high: float

    def excludes_zero(self) -> bool:
        return self.low > 0 or self.high < 0

    def percent(self, signed: bool = False) -> str:
        """`41.7 [27.1, 57.8]` in percentage points (`+8.3 [-2.1, +18.8]` when signed)."""
        f = "{:+.1f}" if signed else "{:.1f}"
        return f"{f.format(100 * self.estimate)} [{f.format(100 * self.low)}, {f.format(100 * self.high)}]"


def wilson(successes: int, trials: int, z: float = Z95) -> Interval:
    """Wilson score interval of a binomial proportion (Wilson 1927), 95% by default."""
    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(f"wilson: need 0 <= successes <= trials and trials >= 1, got {successes}/{trials}")
    p = successes / trials
    denominator = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return Interval(p, max(0.0, centre - half), min(1.0, centre + half))


def paired_outcomes(episodes_by_policy: list[list[dict]], setting: str, tasks: list[str]) -> np.ndarray | None:
    """(policies, tasks, trials) success array over the seeds every policy ran, per task, in seed order.

    `episodes_by_policy` holds each policy's evaluate `episodes` records ({task, setting, seed, success, ...}).
    Tasks must share one trial count after pairing; None when some task has no seed common to all policies."""
    by_policy = [{(e["task"], int(e["seed"])): bool(e["success"]) for e in episodes if e["setting"] == setting}
                 for episodes in episodes_by_policy]
    rows = []
    for task in tasks:
        seeds = sorted(set.intersection(*({s for t, s in outcomes if t == task} for outcomes in by_policy)))
        if not seeds:
            return None
        rows.append([[outcomes[(task, s)] for s in seeds] for outcomes in by_policy])
    counts = {len(r[0]) for r in rows}
    if len(counts) != 1:
        raise ValueError(f"paired_outcomes: tasks have different paired trial counts {sorted(counts)}")
    return np.array(rows, dtype=float).transpose(1, 0, 2)


def bootstrap_task_means(outcomes: np.ndarray, resamples: int = BOOTSTRAP_RESAMPLES,
                         seed: int = BOOTSTRAP_SEED) -> np.ndarray:
    """(policies, resamples): the mean over tasks of each resample, seeds resampled per task and shared
    across policies (the paired bootstrap)."""
    policies, tasks, trials = outcomes.shape
    rng = np.random.default_rng(seed)
    index = rng.integers(0, trials, size=(resamples, tasks, trials))
    picked = np.take_along_axis(outcomes[:, None], np.broadcast_to(index, (policies, *index.shape)), axis=3)
    return picked.mean(axis=(2, 3))


def percentile_interval(estimate: float, samples: np.ndarray, level: float = 0.95) -> Interval:
    low, high = np.quantile(samples, [(1 - level) / 2, (1 + level) / 2])
    return Interval(float(estimate), float(low), float(high))


def average_intervals(outcomes: np.ndarray, resamples: int = BOOTSTRAP_RESAMPLES,
                      seed: int = BOOTSTRAP_SEED) -> list[Interval]:
    """Per policy: mean over tasks of the success rate, with its paired-bootstrap 95% interval."""
    samples = bootstrap_task_means(outcomes, resamples, seed)
    return [percentile_interval(outcomes[p].mean(), samples[p]) for p in range(len(outcomes))]


def difference_interval(outcomes: np.ndarray, a: int, b: int, resamples: int = BOOTSTRAP_RESAMPLES,
                        seed: int = BOOTSTRAP_SEED) -> Interval:
    """Average over tasks of policy a minus policy b, with its paired-bootstrap 95% interval."""
    samples = bootstrap_task_means(outcomes[[a, b]], resamples, seed)
    return percentile_interval(outcomes[a].mean() - outcomes[b].mean(), samples[0] - samples[1])


def paired_correlation(outcomes: np.ndarray, a: int, b: int) -> float:
    """Correlation of policy a's and b's outcomes on the same seed, within task (each task's mean removed):
    the rho that `trials_needed` assumes. nan when either policy's outcomes do not vary within a task."""
    x = outcomes[a] - outcomes[a].mean(axis=1, keepdims=True)
    y = outcomes[b] - outcomes[b].mean(axis=1, keepdims=True)
    scale = math.sqrt((x * x).sum() * (y * y).sum())
    return float((x * y).sum() / scale) if scale else float("nan")


def sample_paired(p_a: float, p_b: float, correlation: float, shape: tuple[int, ...],
                  rng: np.random.Generator) -> np.ndarray:
    """(2, *shape) paired Bernoulli outcomes with success rates p_a, p_b and the given correlation of the
    paired outcomes (drawn from their 2x2 joint distribution)."""
    both = p_a * p_b + correlation * math.sqrt(p_a * (1 - p_a) * p_b * (1 - p_b))
    joint = [both, p_a - both, p_b - both, 1 - p_a - p_b + both]   # (1,1) (1,0) (0,1) (0,0)
    if min(joint) < -1e-12:
        raise ValueError(f"correlation {correlation} is impossible for rates {p_a}, {p_b}")
    cell = rng.choice(4, size=shape, p=np.clip(joint, 0, None) / sum(np.clip(joint, 0, None)))
    return np.stack([(cell == 0) | (cell == 1), (cell == 0) | (cell == 2)]).astype(float)


def difference_power(trials: int, p_base: float, effect: float, correlation: float, tasks: int = 4,
                     simulations: int = 400, resamples: int = 2000, seed: int = 0) -> float:
    """Fraction of simulated paired evaluations whose bootstrap 95% interval of the average difference
    excludes 0, for a real `effect` (every task: rate p_base vs p_base + effect)."""
    rng = np.random.default_rng(seed)
    hits = 0
    for i in range(simulations):
        outcomes = sample_paired(p_base + effect, p_base, correlation, (tasks, trials), rng)
        hits += difference_interval(outcomes, 0, 1, resamples, seed=i).low > 0
    return hits / simulations


def trials_needed(p_base: float, effect: float, correlation: float, tasks: int = 4,
                  power_z: float = 0.0) -> int:
    """Normal-approximation trials per task for the 95% interval of the average paired difference to exclude
    0: (Z95 + power_z)^2 * var(d) / (tasks * effect^2), with var(d) = var_a + var_b - 2 rho sd_a sd_b.
    power_z = 0 puts the interval's edge at 0 for the expected effect (50% power); 0.8416 gives 80%."""
    p_a = p_base + effect
    var_a, var_b = p_a * (1 - p_a), p_base * (1 - p_base)
    var_d = var_a + var_b - 2 * correlation * math.sqrt(var_a * var_b)
    return math.ceil((Z95 + power_z) ** 2 * var_d / (tasks * effect * effect))


def _stratum_sums(numerator: np.ndarray, denominator: np.ndarray, strata: list[str], resamples: int,
                  seed: int) -> list[tuple[str, float, float, np.ndarray, np.ndarray]]:
    """Per stratum: its numerator and denominator sums, and those of `resamples` bootstrap resamples of its
    units (one resample drawn for both sums, so the pairing holds)."""
    numerator, denominator = np.asarray(numerator, float), np.asarray(denominator, float)
    if numerator.shape != denominator.shape or len(numerator) != len(strata) or not len(strata):
        raise ValueError(f"ratio interval: {numerator.shape}, {denominator.shape} and {len(strata)} strata differ")
    rng = np.random.default_rng(seed)
    sums = []
    for stratum in sorted(set(strata)):
        members = np.flatnonzero(np.asarray(strata) == stratum)
        picked = members[rng.integers(0, len(members), size=(resamples, len(members)))]
        sums.append((stratum, numerator[members].sum(), denominator[members].sum(),
                     numerator[picked].sum(axis=1), denominator[picked].sum(axis=1)))
    return sums


def ratio_interval(numerator: np.ndarray, denominator: np.ndarray, strata: list[str],
                   resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED) -> Interval:
    """sum(numerator) / sum(denominator) over units (episodes), with a 95% bootstrap interval that resamples
    units within each stratum (task) and applies one resample to both sums, so the pairing holds. The goal-
    information ratio: per-episode summed errors with the shuffled goal over those with the true goal."""
    sums = _stratum_sums(numerator, denominator, strata, resamples, seed)
    top, bottom = sum(s[3] for s in sums), sum(s[4] for s in sums)
    return percentile_interval(sum(s[1] for s in sums) / sum(s[2] for s in sums), top / bottom)


def mean_ratio_interval(numerator: np.ndarray, denominator: np.ndarray, strata: list[str],
                        resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED) -> Interval:
    """The mean over strata (tasks) of each stratum's sum(numerator) / sum(denominator), with the same
    stratified bootstrap as ratio_interval. Each task counts once, whatever its episodes' lengths and its
    benchmark's error scale: the goal-information ratio averaged over tasks of several benchmarks."""
    sums = _stratum_sums(numerator, denominator, strata, resamples, seed)
    estimate = float(np.mean([s[1] / s[2] for s in sums]))
    return percentile_interval(estimate, np.mean([s[3] / s[4] for s in sums], axis=0))
