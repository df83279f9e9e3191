"""gift_core.report on hand-built metrics files: intervals in every success table, paired differences, the
GT-goal upper bound, population std over seeds, the overhead's edit time, the goal-information table, figures."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from gift_core import paths, report, stats
from gift_core.config import setting_initials

ROOT = Path(__file__).resolve().parent.parent

TASKS = ["pick", "move_near", "drawer", "stack"]
SETTINGS = ["visual_matching", "variant_aggregation"]
OFFSET = 100000


def write_evaluation(directory, backbone: str, policy: str, source: str, rates: dict[str, float],
                     trials: int = 24, seed: int = 42, benchmark: str = "tabletop", settings=SETTINGS,
                     episodes: bool = True, rng_seed: int = 0, seeds: str = "evaluation", offset: int = OFFSET,
                     name: str | None = None, exact: bool = False, tasks: list[str] = TASKS) -> dict:
    """An evaluate metrics file as tasks/evaluate.py writes it; trial i of a task succeeds when the seed's
    shared 'difficulty' u_i is below the rate (so policies are positively correlated across seeds).
    `exact`: u_i = (i + 0.5) / trials, so a rate r is exactly r x trials successes."""
    shape = (len(settings), len(tasks), trials)
    difficulty = (np.broadcast_to((np.arange(trials) + 0.5) / trials, shape) if exact
                  else np.random.default_rng(rng_seed).random(shape))
    records, per_setting = [], {}
    for s, setting in enumerate(settings):
        success = {}
        for t, task in enumerate(tasks):
            wins = difficulty[s, t] < rates[task]
            success[task] = float(wins.mean())
            records += [{"task": task, "setting": setting, "seed": offset + i, "success": bool(w), "length": 20}
                        for i, w in enumerate(wins)]
        per_setting[setting] = {"episodes": trials * len(tasks), "success": success,
                                "episode_length": {t: 20.0 for t in tasks},
                                "success_mean": float(np.mean(list(success.values()))), "mean_episode_length": 20.0,
                                "step_latency_ms": 2.0 if policy == "base" else 2.5, "reset_latency_ms": 1.0,
                                "episode_seconds": 1.0 if policy == "base" else 1.2}
    metrics = {"backbone": backbone, "policy": policy, "benchmark": benchmark, "source": source, "seed": seed,
               "uses_goal": policy not in ("base", "baseline"), "seeds": seeds, "trials_per_task": trials,
               "wall_seconds": 1.0, "settings": per_setting}
    if episodes:
        metrics["episodes"] = sorted(records, key=lambda r: (r["setting"], r["task"], r["seed"]))
    directory.mkdir(parents=True, exist_ok=True)
    name = name or f"{backbone}-{policy}-{benchmark}-{source}-{seed}.json"
    (directory / name).write_text(json.dumps(metrics))
    return metrics


RATES = {"base": dict(zip(TASKS, [0.4, 0.3, 0.6, 0.2])), "baseline": dict(zip(TASKS, [0.45, 0.3, 0.6, 0.25])),
         "gift": dict(zip(TASKS, [0.7, 0.6, 0.8, 0.5]))}


@pytest.fixture
def runs(tmp_path):
    evaluate = tmp_path / "evaluate"
    for policy, rates in RATES.items():
        write_evaluation(evaluate, "mini-cogact", policy, "gt", rates)
    write_evaluation(evaluate, "mini-cogact", "gift", "ours", {t: r - 0.1 for t, r in RATES["gift"].items()})
    return report.load_evaluations(evaluate).runs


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
    runs = report.load_evaluations(tmp_path).runs
    table = report.main_results(runs, ["mini-pi0"], ["base"], "tabletop", ["visual_matching"], TASKS, "gt", 42)
    m = runs[("mini-pi0", "base", "tabletop", "visual_matching", "gt", 42)]
    cells = _cells(table, "mini-pi0")
    assert cells[0] == stats.wilson(round(m["success"]["pick"] * 12), 12).percent()
    assert cells[-1] == f"{100 * m['success_mean']:.1f}"   # no episodes: no bootstrap interval


def test_seed_table_uses_population_std(tmp_path):
    for seed, shift in ((42, 0.0), (22, 0.1), (62, -0.1)):
        write_evaluation(tmp_path, "mini-cogact", "gift", "ours", {t: r + shift for t, r in RATES["gift"].items()},
                         seed=seed, settings=["visual_matching"], rng_seed=seed)
    runs = report.load_evaluations(tmp_path).runs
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


def test_the_goal_information_table_prints_the_ratio_interval():
    """The shuffled / true ratio is read with its bootstrap interval over episodes (goal_info's `ratios`)."""
    ratios = {"shuffled_over_true": {"estimate": 1.25, "low": 1.104, "high": 1.4}}
    result = {"benchmark": "tabletop", "backbone": "mini-cogact", "episodes": 12, "metric": "normalised L1",
              "policies": {"gift": {"true": 0.04, "shuffled": 0.05, "no_info": 0.06, "ratios": ratios}}}
    table = report.goal_information([result])
    assert table.rows[0][6] == "1.250 [1.104, 1.400]"
    assert "95% bootstrap interval over episodes" in table.note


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


def _average(cell: str) -> float:
    return float(cell.split()[0])


def test_every_row_reads_the_exact_run_of_the_current_stages(tmp_path, monkeypatch):
    """Issue #23's case. The main results use `ours` goals (as profiles/paper.yaml does); the `gt` runs of the
    embedded default are still in metrics/evaluate (DVC leaves an old source's files), and so is a validation
    run as `run-stage evaluate --seeds validation` wrote it before. Now: base 0/8, GIFT 4/8 per task; the stale
    gt base 8/8. The table must read base 0.0 and GIFT - base +50.0 (it read base 100.0 and -50.0)."""
    from dvc.repo import Repo

    from gift_core.config import load_params
    from tasks import report as report_stage

    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    raw["backbones"] = ["mini-cogact"]
    raw["evaluate"].update(benchmarks=["tabletop"], goal_source="ours", extra_goal_sources=[], trials_per_task=8)
    raw["ablations"].update(benchmark="tabletop", goal_sources=[])
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    (tmp_path / "dvc.yaml").write_text((ROOT / "dvc.yaml").read_text())
    Repo.init(str(tmp_path), no_scm=True).close()
    monkeypatch.chdir(tmp_path)
    params = load_params(tmp_path / "params.yaml")
    evaluate = tmp_path / "metrics" / "evaluate"
    rate = {"none": dict.fromkeys(TASKS, 0.0), "half": dict.fromkeys(TASKS, 0.5), "all": dict.fromkeys(TASKS, 1.0)}
    now = {"base": write_evaluation(evaluate, "mini-cogact", "base", "ours", rate["none"], trials=8, exact=True),
           "gift": write_evaluation(evaluate, "mini-cogact", "gift", "ours", rate["half"], trials=8, exact=True)}
    for policy in ("base", "gift"):   # the embedded default's runs, left behind
        write_evaluation(evaluate, "mini-cogact", policy, "gt", rate["all"], trials=8)
    write_evaluation(evaluate, "mini-cogact", "base", "ours", rate["all"], trials=8, seeds="validation",
                     offset=params.evaluate.validation_seed_offset,
                     name="mini-cogact-base-tabletop-ours-42-validation.json")
    assert [s["success"] for s in now["gift"]["settings"].values()] == [rate["half"]] * 2

    evaluations = report_stage.load_evaluations(params)
    assert evaluations.ignored == {
        "mini-cogact-base-tabletop-gt-42.json": "no stage of dvc.yaml writes it",
        "mini-cogact-gift-tabletop-gt-42.json": "no stage of dvc.yaml writes it",
        "mini-cogact-base-tabletop-ours-42-validation.json": "no stage of dvc.yaml writes it"}
    note = report.ignored_note(evaluations.ignored)
    assert all(f"`{name}`: no stage of dvc.yaml writes it" in note for name in evaluations.ignored), note
    main = report_stage.build_tables(params, evaluations.runs)[0]
    assert "`ours` goals, goal seed 42" in main.title
    expected = {"mini-cogact": now["base"], "mini-cogact+GIFT (editor goals)": now["gift"]}
    for setting in SETTINGS:
        rows = {row[1]: row[2:] for row in main.rows if row[0] == setting_initials(setting)}
        missing = ["mini-cogact+fine-tune, no goal", "Δ mini-cogact: GIFT (editor goals) − fine-tune, no goal"]
        assert set(rows) == {*expected, *missing, "Δ mini-cogact: GIFT (editor goals) − base"}, rows   # no GT row
        assert all(rows[label] == ["n/a"] * 5 for label in missing), rows
        for label, metrics in expected.items():   # every cell from its own run's episodes
            episodes = [e for e in metrics["episodes"] if e["setting"] == setting]
            for task, cell in zip(TASKS, rows[label]):
                wins = sum(e["success"] for e in episodes if e["task"] == task)
                assert cell == stats.wilson(wins, 8).percent(), (label, task)
            assert _average(rows[label][-1]) == 100 * metrics["settings"][setting]["success_mean"]
        assert _average(rows["Δ mini-cogact: GIFT (editor goals) − base"][-1]) == 50.0
    report_stage.write_summary(params, evaluations.runs)
    summary = json.loads((tmp_path / "metrics" / "summary" / "tabletop-mini-cogact.json").read_text())
    assert summary == {"base": {"VM": 0.0, "VA": 0.0}, "gift": {"VM": 0.5, "VA": 0.5}, "baseline": {}}
    assert not (tmp_path / "metrics" / "summary" / "goal_dependent.json").exists()   # no goal_info yet

    # with a goal_info result: its groups per benchmark, and the goal-dependent average across benchmarks
    import torch
    from gift_core import goal_info

    tasks = ["stack", "stack", "pick", "pick"]
    errors = {"true": torch.ones(4), "shuffled": torch.tensor([1.2, 1.2, 1.0, 1.0]), "no_info": torch.ones(4)}
    result = goal_info._summary(errors, {}, torch.arange(4), tasks, goal_info.shuffled_partners(tasks), "m")
    info = {"benchmark": "tabletop", "backbone": "mini-cogact", "episodes": 4, "metric": "m",
            "policies": {"gift": result}}
    (tmp_path / "metrics" / "goal_info").mkdir(parents=True)
    (tmp_path / "metrics" / "goal_info" / "tabletop-mini-cogact.json").write_text(json.dumps(info))
    report_stage.write_summary(params, evaluations.runs)
    summary = json.loads((tmp_path / "metrics" / "summary" / "tabletop-mini-cogact.json").read_text())
    assert summary["goal_information"]["gift"]["goal_dependent"]["estimate"] == pytest.approx(1.2)
    average = json.loads((tmp_path / "metrics" / "summary" / "goal_dependent.json").read_text())
    assert average == {"goal_information": {"mini-cogact": {"gift": {"estimate": 1.2, "low": 1.2, "high": 1.2,
                                                                     "episodes": 2}}}}
    tables = {t.name: t for t in report_stage.build_tables(params, evaluations.runs)}
    assert tables["goal_information_goal_dependent"].rows[0][2] == "tabletop/stack"

    # a goal_info file no current stage writes (a backbone since dropped from params) is read by neither the
    # tables nor the summaries, so the two agree, and the report names it as not read
    stale = {**info, "backbone": "mini-pi0"}
    (tmp_path / "metrics" / "goal_info" / "tabletop-mini-pi0.json").write_text(json.dumps(stale))
    tables = {t.name: t for t in report_stage.build_tables(params, evaluations.runs)}
    assert {row[1] for row in tables["goal_information"].rows} == {"mini-cogact"}
    assert [row[0] for row in tables["goal_information_goal_dependent"].rows] == ["mini-cogact"]
    results, ignored = report_stage.load_goal_info()
    assert [(r["benchmark"], r["backbone"]) for r in results] == [("tabletop", "mini-cogact")]
    assert ignored == {"tabletop-mini-pi0.json": "no stage of dvc.yaml writes it"}
    report_stage.write_summary(params, evaluations.runs)
    assert json.loads((tmp_path / "metrics" / "summary" / "goal_dependent.json").read_text()) == average


def test_a_run_on_other_seeds_is_left_out(tmp_path):
    """Without the current stages' names to go by (a library caller), the seed range still decides."""
    write_evaluation(tmp_path, "mini-cogact", "base", "gt", RATES["base"])
    write_evaluation(tmp_path, "mini-cogact", "gift", "gt", RATES["gift"], seeds="validation", offset=200000)
    write_evaluation(tmp_path, "mini-cogact", "baseline", "gt", RATES["baseline"], offset=OFFSET + 1)
    evaluations = report.load_evaluations(tmp_path, seed_range=range(OFFSET, OFFSET + 24))
    assert {key[1] for key in evaluations.runs} == {"base"}
    assert evaluations.ignored == {
        "mini-cogact-gift-tabletop-gt-42.json": "validation seeds, not evaluation",
        "mini-cogact-baseline-tabletop-gt-42.json":
            f"episode seeds {OFFSET + 1}..{OFFSET + 24} (24), not {OFFSET}..{OFFSET + 23} (24)"}


def test_modality_table_states_the_fine_tune_budget_it_ran(tmp_path):
    """The paper's 'Epochs' column: a step budget (finetune.steps) is shown as steps, not as 1 epoch."""
    from gift_core.config import TrainParams

    evaluate = tmp_path / "evaluate"
    for policy in ("base", "gift", "no_language"):
        write_evaluation(evaluate, "mini-cogact", policy, "gt", RATES.get(policy, RATES["gift"]))
    runs = report.load_evaluations(evaluate).runs
    for budget, shown in ((TrainParams(epochs=1, batch_size=32, lr=3e-4, steps=500), "500 steps"),
                          (TrainParams(epochs=2, batch_size=32, lr=3e-4), "2 epochs"),
                          (TrainParams(epochs=1, batch_size=32, lr=3e-4), "1 epoch")):
        table = report.modality_ablation(runs, "mini-cogact", "tabletop", "visual_matching", TASKS, "gt", 42,
                                         report.finetune_budget(budget))
        assert table.header[1] == "Fine-tune"
        assert [row[1] for row in table.rows] == ["--", shown, shown, "", ""]   # then the two Δ rows


def test_the_ablation_tables_pair_gift_against_each_row(tmp_path):
    """The paper's rankings (ZeroConv vs FiLM vs cross-attention, contrast, language) are read from GIFT minus
    each row, paired by seed, in the table itself; a row not run gives n/a."""
    evaluate = tmp_path / "evaluate"
    rates = {"base": RATES["base"], "gift": RATES["gift"], "film": {t: r - 0.2 for t, r in RATES["gift"].items()},
             "no_contrast": RATES["gift"]}
    for policy, rate in rates.items():
        write_evaluation(evaluate, "mini-cogact", policy, "gt", rate, exact=True)
    runs = report.load_evaluations(evaluate).runs
    table = report.injection_ablation(runs, "mini-cogact", "tabletop", "visual_matching", TASKS, "gt", 42)
    differences = {row[0]: row[1:] for row in table.rows if row[0].startswith("Δ")}
    assert list(differences) == ["Δ GIFT − Base", "Δ GIFT − GIFT w/o semantic contrast", "Δ GIFT − GIFT w/ FiLM",
                                 "Δ GIFT − GIFT w/ cross-attention"]
    found = {p: runs[("mini-cogact", p, "tabletop", "visual_matching", "gt", 42)] for p in rates}
    for label, policy in (("Δ GIFT − Base", "base"), ("Δ GIFT − GIFT w/ FiLM", "film")):
        for value, group in zip(differences[label], [[t] for t in TASKS] + [TASKS]):
            paired = stats.paired_outcomes([found["gift"]["episodes"], found[policy]["episodes"]], "visual_matching",
                                           group)
            assert value == stats.difference_interval(paired, 0, 1).percent(signed=True)
    wins = {p: sum(e["success"] for e in found[p]["episodes"] if e["setting"] == "visual_matching") for p in rates}
    assert float(differences["Δ GIFT − GIFT w/ FiLM"][-1].split()[0]) == round(
        100 * (wins["gift"] - wins["film"]) / (24 * len(TASKS)), 1) > 15
    assert differences["Δ GIFT − GIFT w/o semantic contrast"][-1].startswith("+0.0")
    assert differences["Δ GIFT − GIFT w/ cross-attention"] == ["n/a"] * 5
    assert set(table.chart["Avg."][""]) == {"Base", "GIFT w/o semantic contrast", "GIFT w/ FiLM", "GIFT"}


def test_every_ablation_table_names_its_benchmark(tmp_path):
    """The injection / modality tables and the goal-quality / seed tables run on different benchmarks
    (`ablations`, `goal_quality`), so each title says which."""
    runs = report.load_evaluations(tmp_path).runs
    tables = [report.injection_ablation(runs, "mini-cogact", "metaworld_goal_hidden", "visual_matching", TASKS, "gt", 42),
              report.modality_ablation(runs, "mini-cogact", "metaworld_goal_hidden", "visual_matching", TASKS, "gt", 42,
                                       "1500 steps"),
              report.goal_quality(runs, "mini-cogact", "tabletop", "visual_matching", TASKS, 42),
              report.seed_robustness(runs, "mini-cogact", "tabletop", "visual_matching", TASKS, "ours", [42, 22])]
    assert ["on metaworld_goal_hidden" in t.title for t in tables] == [True, True, False, False]
    assert ["on tabletop" in t.title for t in tables] == [False, False, True, True]


def test_where_only_the_goal_image_names_the_target_gt_is_paired_against_each_source(tmp_path):
    """#21 want 2: on the ablation benchmark the goal-source table holds the sources run there (gt, degraded and
    the editor's main-results goals), with GT minus each, paired by seed; its note says why."""
    from gift_core.config import load_params
    from tasks.report import build_tables

    evaluate = tmp_path / "evaluate"
    tasks = ["reach-v3", "push-v3"]
    for source, rate in (("gt", 0.7), ("degraded", 0.2), ("ours", 0.15), ("susie", 0.5)):
        write_evaluation(evaluate, "mini-cogact", "gift", source, dict.fromkeys(tasks, rate),
                         benchmark="metaworld_goal_hidden", settings=["visual_matching"], tasks=tasks)
    runs = report.load_evaluations(evaluate).runs
    params = load_params(ROOT / "params.yaml")
    tables = {t.name: t for t in build_tables(params, runs)}
    table = tables["ablation_goal_quality_metaworld_goal_hidden"]
    assert "on metaworld_goal_hidden" in table.title and "instruction" in table.note
    assert table.header == ["Task", "Degraded", "Ours", "GT Goal", "GT Goal − Degraded", "GT Goal − Ours"]
    found = {s: runs[("mini-cogact", "gift", "metaworld_goal_hidden", "visual_matching", s, 42)]
             for s in ("gt", "degraded", "ours")}
    for column, source in ((-2, "degraded"), (-1, "ours")):
        for row, group in zip(table.rows, [[t] for t in tasks] + [tasks]):
            paired = stats.paired_outcomes([found["gt"]["episodes"], found[source]["episodes"]], "visual_matching",
                                           group)
            assert row[column] == stats.difference_interval(paired, 0, 1).percent(signed=True)
    assert tables["ablation_goal_quality"].header[1:7] == [label for _, label in report.GOAL_COLUMNS]
    # where the first frame or the instruction can name the target, the note does not say it cannot
    elsewhere = report.target_goal_quality(runs, "mini-cogact", "tabletop", "visual_matching", TASKS, 42, ["degraded"])
    assert "instruction" not in elsewhere.note


def test_goal_quality_table_pairs_each_source_against_the_editors(tmp_path):
    """#22: `ours_filtered`'s effect against `ours`, and the GT goal's margin over `ours`, with paired intervals."""
    evaluate = tmp_path / "evaluate"
    for source, shift in (("ours", 0.0), ("ours_filtered", 0.1), ("gt", 0.2), ("degraded", -0.2)):
        write_evaluation(evaluate, "mini-cogact", "gift", source, {t: r + shift for t, r in RATES["base"].items()})
    runs = report.load_evaluations(evaluate).runs
    table = report.goal_quality(runs, "mini-cogact", "tabletop", "visual_matching", TASKS, 42)
    assert table.header[-2:] == ["Ours (filtered) − Ours", "GT Goal − Ours"]
    found = {s: runs[("mini-cogact", "gift", "tabletop", "visual_matching", s, 42)] for s in ("ours", "ours_filtered", "gt")}
    for column, source in ((-2, "ours_filtered"), (-1, "gt")):
        for row, group in zip(table.rows, [[t] for t in TASKS] + [TASKS]):
            paired = stats.paired_outcomes([found[source]["episodes"], found["ours"]["episodes"]], "visual_matching",
                                           group)
            assert row[column] == stats.difference_interval(paired, 0, 1).percent(signed=True)
    assert table.rows[-1][-1].startswith("+")
    assert [row[table.header.index("SuSIE")] for row in table.rows] == ["n/a"] * 5   # a source not run


def test_the_overhead_table_reads_the_goal_quality_setting():
    """The overhead runs on goal_quality's benchmark, so on its setting too (validated against that benchmark's
    settings), not on the benchmark's first setting, which need not be it."""
    import copy

    from gift_core.config import validate_params
    from tasks.report import build_tables

    raw = copy.deepcopy(yaml.safe_load((ROOT / "params.yaml").read_text()))
    raw["benchmarks"][raw["goal_quality"]["benchmark"]]["settings"] = ["variant_aggregation", "visual_matching"]
    params = validate_params(raw)
    assert params.goal_quality.setting == "visual_matching"
    overhead = next(t for t in build_tables(params, {}) if t.name == "overhead")
    assert report.SETTING_NAMES["visual_matching"] in overhead.title


def test_the_training_runs_table_pools_gift_and_its_twin_over_fine_tune_seeds(tmp_path):
    """Each extra training run's evaluation (policy `gift-seed1`) is one column; the table shows GIFT − twin per
    run, then pooled: per seed, each policy's success averaged over the runs, paired."""
    directory = tmp_path / "evaluate"
    written = {}
    for run, shift in ((None, 0.0), (1, -0.3)):
        for policy, rng_seed in (("gift", 1), ("baseline", 2)):
            rates = {t: min(1.0, max(0.0, r + (shift if policy == "gift" else 0.0)))
                     for t, r in RATES[policy].items()}
            metrics = write_evaluation(directory, "mc", paths.trained_variant(policy, run), "gt", rates,
                                       rng_seed=rng_seed + 10 * (run or 0), settings=["visual_matching"])
            written[(policy, run)] = metrics["episodes"]
    runs = report.load_evaluations(directory).runs
    table = report.training_runs(runs, ["mc"], "tabletop", ["visual_matching"], TASKS, "gt", 42, [0, 1])
    [row] = table.rows
    per_run = [stats.difference_interval(stats.paired_outcomes([written[("gift", r)], written[("baseline", r)]],
                                                               "visual_matching", TASKS), 0, 1) for r in (None, 1)]
    assert row[2:4] == [v.percent(signed=True) for v in per_run]
    assert per_run[0].estimate > 0 > per_run[1].estimate          # the runs disagree, as the README's did
    each = [stats.paired_outcomes([written[(p, r)]], "visual_matching", TASKS)[0]
            for r in (None, 1) for p in ("gift", "baseline")]
    pooled = np.stack([(each[0] + each[2]) / 2, (each[1] + each[3]) / 2])
    gift, twin = stats.average_intervals(pooled)
    assert row[4:] == [gift.percent(), twin.percent(), stats.difference_interval(pooled, 0, 1).percent(signed=True),
                       "2"]
    assert table.chart["VM GIFT − twin, Avg."]["mc"].keys() == {"run seed 0", "run seed 1", "pooled"}
    assert report.bar_chart(table, tmp_path / "training_runs.png").stat().st_size > 1000   # negative bars plot
    (directory / "mc-baseline-seed1-tabletop-gt-42.json").unlink()   # a run not yet evaluated: left out
    [row] = report.training_runs(report.load_evaluations(directory).runs, ["mc"], "tabletop", ["visual_matching"],
                                 TASKS, "gt", 42, [0, 1]).rows
    assert row[3] == "n/a" and row[-1] == "1" and row[-2] == per_run[0].percent(signed=True)


def test_the_training_runs_goal_information_table_shows_each_run_of_gift(tmp_path):
    """Per benchmark and backbone, `gift`'s shuffled / true in the main run and `gift-seedK`'s in each extra run,
    on the goal-dependent tasks; a run outside extra_training_seeds is left out, a missing one is n/a."""
    import torch
    from gift_core import goal_info

    tasks = ["stack", "stack", "pick", "pick"]

    def result(shuffled: list[float], policy: str, seed: int | None) -> dict:
        errors = {"true": torch.ones(4), "shuffled": torch.tensor(shuffled), "no_info": torch.ones(4)}
        summary = goal_info._summary(errors, {}, torch.arange(4), tasks, goal_info.shuffled_partners(tasks), "m")
        return {"benchmark": "tabletop", "backbone": "mc", "episodes": 4, "metric": "m", "policies": {policy: summary},
                **({} if seed is None else {"training_seed": seed})}

    results = [result([1.2, 1.2, 1.0, 1.0], "gift", None), result([1.0, 1.0, 1.5, 1.5], "gift-seed1", 1),
               result([3.0, 3.0, 3.0, 3.0], "gift-seed7", 7)]
    table = report.training_runs_goal_information(results, [0, 1, 2])
    expected = [report.interval_cell(report.goal_information_summary(r["policies"][p], "tabletop")["goal_dependent"],
                                     digits=3) for r, p in zip(results, ("gift", "gift-seed1"))]
    assert table.rows == [["tabletop", "mc", "goal_dependent", *expected, "n/a"]]
    assert expected[0].startswith("1.200") and expected[1].startswith("1.000")   # run 1 ignores its goal on stack
    assert table.chart["tabletop goal_dependent"]["mc"].keys() == {"run seed 0", "run seed 1"}
    assert report.bar_chart(table, tmp_path / "runs.png").stat().st_size > 1000
