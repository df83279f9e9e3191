"""gift_core.report on hand-built metrics files: intervals in every success table, paired differences, the
GT-goal upper bound, population std over seeds, the overhead's edit time, the goal-information table, figures."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from gift_core import report, stats

TASKS = ["pick", "move_near", "drawer", "stack"]
SETTINGS = ["visual_matching", "variant_aggregation"]
OFFSET = 100000


def write_evaluation(directory, backbone: str, policy: str, source: str, rates: dict[str, float],
                     trials: int = 24, seed: int = 42, benchmark: str = "tabletop", settings=SETTINGS,
                     episodes: bool = True, rng_seed: int = 0) -> dict:
    """An evaluate metrics file as tasks/evaluate.py writes it; trial i of a task succeeds when the seed's
    shared 'difficulty' u_i is below the rate (so policies are positively correlated across seeds)."""
    difficulty = np.random.default_rng(rng_seed).random((len(settings), len(TASKS), trials))
    records, per_setting = [], {}
    for s, setting in enumerate(settings):
        success = {}
        for t, task in enumerate(TASKS):
            wins = difficulty[s, t] < rates[task]
            success[task] = float(wins.mean())
            records += [{"task": task, "setting": setting, "seed": OFFSET + i, "success": bool(w), "length": 20}
                        for i, w in enumerate(wins)]
        per_setting[setting] = {"episodes": trials * len(TASKS), "success": success,
                                "episode_length": {t: 20.0 for t in TASKS},
                                "success_mean": float(np.mean(list(success.values()))), "mean_episode_length": 20.0,
                                "step_latency_ms": 2.0 if policy == "base" else 2.5, "reset_latency_ms": 1.0,
                                "episode_seconds": 1.0 if policy == "base" else 1.2}
    metrics = {"backbone": backbone, "policy": policy, "benchmark": benchmark, "source": source, "seed": seed,
               "uses_goal": policy not in ("base", "baseline"), "trials_per_task": trials, "wall_seconds": 1.0,
               "settings": per_setting}
    if episodes:
        metrics["episodes"] = sorted(records, key=lambda r: (r["setting"], r["task"], r["seed"]))
    directory.mkdir(parents=True, exist_ok=True)
    (directory / f"{backbone}-{policy}-{benchmark}-{source}-{seed}.json").write_text(json.dumps(metrics))
    return metrics


RATES = {"base": dict(zip(TASKS, [0.4, 0.3, 0.6, 0.2])), "baseline": dict(zip(TASKS, [0.45, 0.3, 0.6, 0.25])),
         "gift": dict(zip(TASKS, [0.7, 0.6, 0.8, 0.5]))}


@pytest.fixture
def runs(tmp_path):
    evaluate = tmp_path / "evaluate"
    for policy, rates in RATES.items():
        write_evaluation(evaluate, "mini-cogact", policy, "gt", rates)
    write_evaluation(evaluate, "mini-cogact", "gift", "ours", {t: r - 0.1 for t, r in RATES["gift"].items()})
    return report.load_evaluations(evaluate)


def _cells(table: report.Table, label: str, setting: str = "VM") -> list[str]:
    return next(row[2:] for row in table.rows if row[0] == setting and row[1] == label)


def test_main_table_shows_wilson_per_task_and_bootstrap_averages(runs):
    table = report.main_results(runs, ["mini-cogact"], ["base", "gift", "baseline"], "tabletop", SETTINGS,
                                TASKS, "gt", 42)
    gift = runs[("mini-cogact", "gift", "tabletop", "visual_matching", "gt", 42)]
    cells = _cells(table, "mini-cogact+GIFT (GT goals)")
    for task, text in zip(TASKS, cells):
        wins = sum(e["success"] for e in gift["episodes"] if e["task"] == task)
        assert text == stats.wilson(wins, 24).percent()
    outcomes = stats.paired_outcomes([gift["episodes"]], "visual_matching", TASKS)
    assert cells[-1] == stats.average_intervals(outcomes)[0].percent()
    assert re.fullmatch(r"\d+\.\d \[\d+\.\d, \d+\.\d\]", cells[-1])
    # the editor's goals beside the GT upper bound, both settings, and the paired differences
    labels = [row[1] for row in table.rows if row[0] == "VA"]
    assert labels[:4] == ["mini-cogact", "mini-cogact+GIFT (editor goals)", "mini-cogact+GIFT (GT goals)",
                          "mini-cogact+fine-tune, no goal"]
    diff = _cells(table, "Δ mini-cogact: GIFT (GT goals) − base")
    base = runs[("mini-cogact", "base", "tabletop", "visual_matching", "gt", 42)]
    paired = stats.paired_outcomes([gift["episodes"], base["episodes"]], "visual_matching", TASKS)
    assert diff[-1] == stats.difference_interval(paired, 0, 1).percent(signed=True)
    assert diff[-1].startswith("+")
    assert "Δ mini-cogact: GIFT (editor goals) − fine-tune, no goal" in labels
    assert "Wilson" in table.markdown() and "paired bootstrap" in table.markdown()


def test_differences_pair_by_seed(runs):
    """The difference interval on correlated runs is narrower than the two averages' intervals suggest."""
    gift = runs[("mini-cogact", "gift", "tabletop", "visual_matching", "gt", 42)]
    base = runs[("mini-cogact", "base", "tabletop", "visual_matching", "gt", 42)]
    diff = report.difference_values(gift, base, "visual_matching", TASKS)[-1]
    a, b = (report.average_value(m, "visual_matching", TASKS) for m in (gift, base))
    unpaired_half = np.hypot(a.high - a.low, b.high - b.low) / 2
    assert (diff.high - diff.low) / 2 < 0.8 * unpaired_half


def test_files_without_episodes_still_render(tmp_path):
    write_evaluation(tmp_path, "mini-pi0", "base", "gt", RATES["base"], trials=12, episodes=False)
    runs = report.load_evaluations(tmp_path)
    table = report.main_results(runs, ["mini-pi0"], ["base"], "tabletop", ["visual_matching"], TASKS, "gt", 42)
    m = runs[("mini-pi0", "base", "tabletop", "visual_matching", "gt", 42)]
    cells = _cells(table, "mini-pi0")
    assert cells[0] == stats.wilson(round(m["success"]["pick"] * 12), 12).percent()
    assert cells[-1] == f"{100 * m['success_mean']:.1f}"   # no episodes: no bootstrap interval


def test_seed_table_uses_population_std(tmp_path):
    for seed, shift in ((42, 0.0), (22, 0.1), (62, -0.1)):
        write_evaluation(tmp_path, "mini-cogact", "gift", "ours", {t: r + shift for t, r in RATES["gift"].items()},
                         seed=seed, settings=["visual_matching"], rng_seed=seed)
    runs = report.load_evaluations(tmp_path)
    table = report.seed_robustness(runs, "mini-cogact", "tabletop", "visual_matching", TASKS, "ours", [42, 22, 62])
    assert table.header[-1] == "Mean ± Std (population, ddof=0)"
    means = [100 * runs[("mini-cogact", "gift", "tabletop", "visual_matching", "ours", s)]["success_mean"]
             for s in (42, 22, 62)]
    pick = [100 * runs[("mini-cogact", "gift", "tabletop", "visual_matching", "ours", s)]["success"]["pick"]
            for s in (42, 22, 62)]
    two = report.seed_robustness(runs, "mini-cogact", "tabletop", "visual_matching", ["pick"], "ours", [42, 22, 62])
    assert two.rows[-1][-1] == f"{np.mean(pick):.1f} ± {np.std(pick):.1f}"   # Avg. over the table's tasks
    assert table.rows[-1][-1] == f"{np.mean(means):.1f} ± {np.std(means):.1f}"
    assert np.std(means) != pytest.approx(np.std(means, ddof=1))
    assert all("[" in c for c in table.rows[0][1:4])


def test_overhead_uses_the_measured_edit_time_and_never_zero(runs):
    args = (runs, {}, None, ["mini-cogact"], "tabletop", "visual_matching", "gt", 42, "ours")
    with_edit = report.overhead(*args[:2], {"ours-42": {"seconds_per_goal": 0.3}}, *args[3:])
    assert with_edit.rows[0][4] == "0.30s" and with_edit.rows[0][6] == "1.00s / 1.50s"
    assert with_edit.rows[0][7] == "+50.0%"
    for goal_stats in ({}, {"ours-42": {}}, {"ours-42": {"seconds_per_goal": 0.0}}):
        table = report.overhead(*args[:2], goal_stats, *args[3:])
        assert table.rows[0][4] == "n/a" and table.rows[0][7] == "n/a" and table.rows[0][6] == "1.00s / n/a"
        assert "GIFT (incl. edit)" not in table.chart["episode cost"]["mini-cogact"]


def test_goal_information_table():
    result = {"benchmark": "tabletop", "backbone": "mini-cogact", "episodes": 12, "metric": "normalised L1",
              "policies": {"gift": {"true": 0.04, "shuffled": 0.05, "no_info": 0.06}}}
    table = report.goal_information([result])
    assert table.rows == [["tabletop", "mini-cogact", "gift", "0.0400", "0.0500", "0.0600", "1.250", "12"]]


def test_figures_have_intervals_and_svg(runs, tmp_path):
    table = report.main_results(runs, ["mini-cogact"], ["base", "gift", "baseline"], "tabletop", SETTINGS,
                                TASKS, "gt", 42)
    assert list(table.chart) == [f"{s} {t}" for s in ("VM", "VA") for t in TASKS + ["Avg."]]
    assert set(table.chart["VM pick"]["mini-cogact"]) == {"base", "GIFT (editor goals)", "GIFT (GT goals)",
                                                          "fine-tune, no goal"}
    png = report.bar_chart(table, tmp_path / "figures" / "main_tabletop.png")
    assert png.stat().st_size > 1000 and png.with_suffix(".svg").stat().st_size > 1000
    assert "<svg" in png.with_suffix(".svg").read_text()


def test_figure_takes_a_bound_a_rounding_error_past_its_estimate(tmp_path):
    """A bootstrap percentile bound can sit a float rounding past the point estimate (seen in a real run:
    matplotlib refused the negative error bar and the report stage failed)."""
    from gift_core.stats import Interval

    table = report.Table(name="t", title="t", header=["x"], rows=[["1"]],
                         chart={"VM Avg.": {"mini-cogact": {"base": Interval(0.140625, 0.1406250000001, 0.19)}}})
    assert report.bar_chart(table, tmp_path / "t.png").exists()
