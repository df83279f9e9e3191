"""Paper-layout tables and bar charts, built only from the metrics files the stages wrote.

Evaluation metrics (metrics/evaluate/<backbone>-<policy>-<benchmark>-<source>-<seed>.json) hold backbone,
policy (its folder's name: a variant, or a further training run's `gift-seed1`), variant, training_seed (the
fine-tune's), benchmark, source, seed, seeds (the seed range: evaluation), trials_per_task and, per setting:
success {task: rate}, success_mean, episode_length {task: mean}, mean_episode_length, step_latency_ms,
episode_seconds; and the per-episode records `episodes` [{task, setting, seed, success, length}], from
which the intervals are computed (gift_core.stats: Wilson per task, paired bootstrap over seeds for averages
and differences)."""

from __future__ import annotations

import json
import textwrap
from dataclasses import dataclass, replace
from pathlib import Path

import matplotlib
import numpy as np

from gift_core import stats
from gift_core.config import setting_initials
from gift_core.atomic import write_file
from gift_core.paths import trained_variant
from gift_core.stats import Interval

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

SETTING_NAMES = {"visual_matching": "Visual Matching", "variant_aggregation": "Variant Aggregation"}
INJECTION_ROWS = [("base", "Base"), ("no_contrast", "GIFT w/o semantic contrast"), ("film", "GIFT w/ FiLM"),
                  ("cross_attn", "GIFT w/ cross-attention"), ("gift", "GIFT")]
MODALITY_ROWS = [("base", "V + L"), ("gift", "V + L + G"), ("no_language", "V + G")]
GOAL_COLUMNS = [("degraded", "Degraded"), ("susie", "SuSIE"), ("turbo", "Turbo"), ("ours", "Ours"),
                ("ours_filtered", "Ours (filtered)"), ("gt", "GT Goal")]
GOAL_DIFFERENCES = [("ours_filtered", "ours"), ("gt", "ours")]   # (a, b): the goal-quality table's a − b columns
# benchmarks where only the goal image names every task's target: all their tasks are goal-specified
GOAL_SPECIFIED_BENCHMARKS = frozenset({"metaworld_goal_hidden"})


Value = Interval | float | None   # a bar: with a 95% interval, a plain number, or missing


@dataclass(frozen=True)
class Table:
    name: str
    title: str
    header: list[str]
    rows: list[list[str]]
    chart: dict[str, dict[str, dict[str, Value]]]   # panel -> group (x position) -> series (bar colour) -> value
    ylabel: str = "success rate (%)"
    scale: float = 100.0                             # chart values are fractions; plotted as percent
    signed: bool = False                             # chart values are differences: both signs, a line at 0
    note: str = ""

    def markdown(self) -> str:
        lines = [f"### {self.title}", "", "| " + " | ".join(self.header) + " |",
                 "|" + "|".join(" --- " for _ in self.header) + "|"]
        lines += ["| " + " | ".join(row) + " |" for row in self.rows]
        return "\n".join(lines) + "\n" + (f"\n{self.note}\n" if self.note else "")


INTERVAL_NOTE = ("Cells: success % [95% interval]; per task the Wilson interval, for Avg. (mean over tasks) and "
                 "for differences (percentage points) the paired bootstrap over seeds "
                 f"({stats.BOOTSTRAP_RESAMPLES} resamples, seed {stats.BOOTSTRAP_SEED}).")


@dataclass
class Evaluations:
    """The runs the tables read, and the files left out with the reason (the report lists them)."""
    runs: dict[tuple, dict]        # (backbone, policy, benchmark, setting, source, seed) -> that setting's metrics
    ignored: dict[str, str]        # file name -> why it is not read


def load_evaluations(metrics_dir: Path, produced: set[str] | None = None, seeds: str = "evaluation",
                     seed_range: range | None = None) -> Evaluations:
    """Every run of one seed range: (backbone, policy, benchmark, setting, source, seed) -> that setting's
    metrics, plus its `trials_per_task` and its per-episode records (`episodes`, empty for older files).

    Left out, with the reason: a file not in `produced` (the names the current stages write: an old goal
    source's run that DVC left behind), a run on another seed range than `seeds` (a validation run), and a
    run whose episodes' seeds are not `seed_range`."""
    runs, ignored = {}, {}
    for path in sorted(Path(metrics_dir).glob("*.json")):
        m = json.loads(path.read_text())
        why = _left_out(path.name, m, produced, seeds, seed_range)
        if why:
            ignored[path.name] = why
            continue
        for setting, values in m["settings"].items():
            episodes = [e for e in m.get("episodes", []) if e["setting"] == setting]
            runs[(m["backbone"], m["policy"], m["benchmark"], setting, m["source"], int(m["seed"]))] = {
                **values, "trials_per_task": m["trials_per_task"], "episodes": episodes}
    return Evaluations(runs, ignored)


NOT_WRITTEN = "no stage of dvc.yaml writes it"   # why a metrics file left behind by an older matrix is not read


def _left_out(name: str, m: dict, produced: set[str] | None, seeds: str, seed_range: range | None) -> str | None:
    if produced is not None and name not in produced:
        return NOT_WRITTEN
    ran_on = m.get("seeds", "evaluation")   # files from before the field existed are evaluation runs
    if ran_on != seeds:
        return f"{ran_on} seeds, not {seeds}"
    found = sorted({int(e["seed"]) for e in m.get("episodes", [])})
    if seed_range is not None and found and found != list(seed_range):
        return (f"episode seeds {found[0]}..{found[-1]} ({len(found)}), not "
                f"{seed_range.start}..{seed_range.stop - 1} ({len(seed_range)})")
    return None


def ignored_note(ignored: dict[str, str]) -> str:
    """A Markdown section naming every metrics file the tables left out, and why."""
    if not ignored:
        return ""
    lines = [f"- `{name}`: {why}" for name, why in sorted(ignored.items())]
    return "### Metrics files not read\n\n" + "\n".join(lines) + "\n"


def pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100.0 * value:.1f}"


def cell(value: Value, signed: bool = False) -> str:
    if isinstance(value, Interval):
        return value.percent(signed)
    return pct(value)


def find_run(runs: dict, backbone: str, policy: str, benchmark: str, setting: str, source: str,
             seed: int) -> dict | None:
    """Exactly that run: a base or baseline run is found under the goal source of the table it belongs to."""
    return runs.get((backbone, policy, benchmark, setting, source, seed))


def task_value(m: dict | None, task: str) -> Value:
    """One task's success rate with its Wilson interval (from the episodes, else rate x trials_per_task)."""
    if not m or task not in m["success"]:
        return None
    episodes = [e for e in m["episodes"] if e["task"] == task]
    if episodes:
        return stats.wilson(sum(bool(e["success"]) for e in episodes), len(episodes))
    trials = m["trials_per_task"]
    return stats.wilson(round(m["success"][task] * trials), trials)


def average_value(m: dict | None, setting: str, tasks: list[str]) -> Value:
    """Mean over tasks with its paired-bootstrap interval (the plain mean when no episodes were kept)."""
    if not m:
        return None
    outcomes = stats.paired_outcomes([m["episodes"]], setting, tasks) if m["episodes"] else None
    return stats.average_intervals(outcomes)[0] if outcomes is not None else _task_mean(m, tasks)


def _task_mean(m: dict, tasks: list[str]) -> float | None:
    rates = [m["success"][t] for t in tasks if t in m["success"]]
    return float(np.mean(rates)) if rates else None


def difference_values(a: dict | None, b: dict | None, setting: str, tasks: list[str]) -> list[Value]:
    """Per task, then the average over tasks: a - b with paired-bootstrap intervals (None without episodes)."""
    if not (a and b and a["episodes"] and b["episodes"]):
        return [None] * (len(tasks) + 1)
    values = []
    for group in [[t] for t in tasks] + [tasks]:
        outcomes = stats.paired_outcomes([a["episodes"], b["episodes"]], setting, group)
        values.append(None if outcomes is None else stats.difference_interval(outcomes, 0, 1))
    return values


def success_values(m: dict | None, setting: str, tasks: list[str]) -> list[Value]:
    """The row of one run: every task (Wilson), then Avg. (paired bootstrap)."""
    return [task_value(m, t) for t in tasks] + [average_value(m, setting, tasks)]


def _chart_row(chart: dict, panels: list[str], group: str, series: str, values: list[Value]) -> None:
    for panel, value in zip(panels, values):
        if value is not None:
            chart.setdefault(panel, {}).setdefault(group, {})[series] = value


def main_results(runs: dict, backbones: list[str], policies: list[str], benchmark: str, settings: list[str],
                 tasks: list[str], source: str, seed: int) -> Table:
    """Per setting and backbone: every policy, GIFT with the editor's (`ours`) goals and with GT goals (the
    upper bound) where those runs exist, then GIFT - base and GIFT - no-goal baseline, paired by seed."""
    gift_sources = list(dict.fromkeys(["ours", "gt", source])) if "gift" in policies else []
    header = ["Setting", "Method", *tasks, "Avg."]
    rows, chart = [], {}
    for setting in settings:
        panels = [f"{setting_initials(setting)} {t}" for t in tasks + ["Avg."]]
        for backbone in backbones:
            found = {}
            for policy in policies:
                for goals in (gift_sources if policy == "gift" else [source]):
                    m = find_run(runs, backbone, policy, benchmark, setting, goals, seed)
                    if policy == "gift" and m is None and goals != source:
                        continue          # the editor-goal run is optional
                    series = _series(policy, goals)
                    found[series] = m
                    values = success_values(m, setting, tasks)
                    rows.append([setting_initials(setting), backbone if policy == "base" else f"{backbone}+{series}",
                                 *map(cell, values)])
                    _chart_row(chart, panels, backbone, series, values)
            for goals in gift_sources:
                for other in ("base", "baseline"):
                    gift, reference = _series("gift", goals), _series(other, goals)
                    if gift in found and reference in found:
                        diff = difference_values(found[gift], found[reference], setting, tasks)
                        rows.append([setting_initials(setting), f"Δ {backbone}: {gift} − {reference}",
                                     *(cell(v, signed=True) for v in diff)])
    title = f"Main results on {benchmark}: success rate (%) per task (`{source}` goals, goal seed {seed})"
    note = INTERVAL_NOTE + " GIFT with GT goals is the upper bound of GIFT with the editor's goals."
    return Table(f"main_{benchmark}", title, header, rows, chart, note=note)


def _series(policy: str, source: str) -> str:
    """A policy's name in tables and legends: base, the no-goal fine-tune (same budget as GIFT), GIFT (GT goals)."""
    if policy == "gift":
        return {"ours": "GIFT (editor goals)", "gt": "GIFT (GT goals)"}.get(source, f"GIFT ({source} goals)")
    return {"base": "base", "baseline": "fine-tune, no goal"}.get(policy, policy)


def pooled_outcomes(episodes_by_run: list[tuple[list[dict], list[dict]]], setting: str,
                    tasks: list[str]) -> np.ndarray | None:
    """(2, tasks, trials): per seed, GIFT's and its twin's success averaged over the training runs (each run a
    (GIFT episodes, twin episodes) pair, all on the same seeds), for a paired bootstrap over seeds. Its interval
    covers the evaluation seeds given these runs; a few runs show the training spread, they do not estimate it."""
    outcomes = stats.paired_outcomes([e for pair in episodes_by_run for e in pair], setting, tasks)
    return None if outcomes is None else np.stack([outcomes[0::2].mean(axis=0), outcomes[1::2].mean(axis=0)])


def training_runs(runs: dict, backbones: list[str], benchmark: str, settings: list[str], tasks: list[str],
                  source: str, seed: int, training_seeds: list[int]) -> Table:
    """GIFT minus its no-goal twin in each training run (`training_seeds[0]`: the main matrix's, then the extra
    runs, `gift-seed1`...), then pooled over the runs found: the success gain with the training luck shown."""
    names = [(training_seeds[0], None), *((s, s) for s in training_seeds[1:])]
    header = ["Setting", "Backbone", *(f"run seed {s}: GIFT − twin" for s, _ in names),
              "pooled GIFT", "pooled twin", "pooled GIFT − twin", "runs pooled"]
    rows, chart = [], {}
    for setting in settings:
        panel = f"{setting_initials(setting)} GIFT − twin, Avg."
        for backbone in backbones:
            pairs, cells = [], []
            for label, extra in names:
                gift, twin = (find_run(runs, backbone, trained_variant(v, extra), benchmark, setting, source, seed)
                              for v in ("gift", "baseline"))
                pair = (gift["episodes"], twin["episodes"]) if gift and twin else None
                outcomes = pooled_outcomes([pair], setting, tasks) if pair else None
                value = None if outcomes is None else stats.difference_interval(outcomes, 0, 1)
                if value is not None:
                    pairs.append(pair)
                    _chart_row(chart, [panel], backbone, f"run seed {label}", [value])
                cells.append(cell(value, signed=True))
            pooled = pooled_outcomes(pairs, setting, tasks) if pairs else None
            if pooled is None:
                rows.append([setting_initials(setting), backbone, *cells, "n/a", "n/a", "n/a", "0"])
                continue
            gift_mean, twin_mean = stats.average_intervals(pooled)
            difference = stats.difference_interval(pooled, 0, 1)
            _chart_row(chart, [panel], backbone, "pooled", [difference])
            rows.append([setting_initials(setting), backbone, *cells, cell(gift_mean), cell(twin_mean),
                         cell(difference, signed=True), str(len(pairs))])
    title = (f"Training runs on {benchmark}: GIFT (`{source}` goals) minus its no-goal twin, average over tasks, "
             f"per fine-tune seed and pooled")
    note = (INTERVAL_NOTE + " Each run fine-tunes GIFT and its twin again from the same base (extra_training_seeds). "
            "Pooled: per seed, a policy's success averaged over the runs; its interval covers the evaluation seeds "
            "given these runs, not a new training run.")
    return Table(f"training_runs_{benchmark}", title, header, rows, chart, ylabel="GIFT − twin (points)",
                 signed=True, note=note)


def _variant_table(name: str, title: str, runs: dict, rows_spec: list[tuple[str, ...]], backbone: str,
                   benchmark: str, setting: str, tasks: list[str], source: str, seed: int,
                   first_columns: list[str]) -> Table:
    """One row per (policy, label, *extra) of `rows_spec`, then GIFT minus each other row, paired by seed."""
    rows, chart, found = [], {}, {}
    for policy, label, *extra in rows_spec:
        found[label] = find_run(runs, backbone, policy, benchmark, setting, source, seed)
        values = success_values(found[label], setting, tasks)
        rows.append([label, *extra, *map(cell, values)])
        _chart_row(chart, tasks + ["Avg."], "", label, values)
    gift = next(label for policy, label, *_ in rows_spec if policy == "gift")
    for policy, label, *extra in rows_spec:
        if policy != "gift":
            difference = difference_values(found[gift], found[label], setting, tasks)
            rows.append([f"Δ {gift} − {label}", *("" for _ in extra), *(cell(v, signed=True) for v in difference)])
    return Table(name, title, [*first_columns, *tasks, "Avg."], rows, chart, note=INTERVAL_NOTE)


def injection_ablation(runs, backbone, benchmark, setting, tasks, source, seed) -> Table:
    title = f"Injection ablation ({backbone} on {benchmark}, {SETTING_NAMES[setting]}): success rate (%)"
    return _variant_table("ablation_injection", title, runs, INJECTION_ROWS, backbone, benchmark, setting,
                          tasks, source, seed, ["Method"])


def finetune_budget(finetune) -> str:
    """The fine-tune's budget as run: `finetune.steps` when set (it replaces the epochs), else the epochs."""
    if finetune.steps is not None:
        return f"{finetune.steps} steps"
    return f"{finetune.epochs} epoch" + ("s" if finetune.epochs != 1 else "")


def modality_ablation(runs, backbone, benchmark, setting, tasks, source, seed, budget: str) -> Table:
    """The paper's modality table; its Epochs column becomes the fine-tune's budget (`finetune_budget`)."""
    title = f"Input-modality ablation ({backbone} on {benchmark}, {SETTING_NAMES[setting]}): success rate (%)"
    rows = [(policy, label, "--" if policy == "base" else budget) for policy, label in MODALITY_ROWS]
    return _variant_table("ablation_modality", title, runs, rows, backbone, benchmark, setting,
                          tasks, source, seed, ["Modalities", "Fine-tune"])


def _columns_table(name: str, title: str, found: dict[str, dict | None], setting: str, tasks: list[str],
                   first: str, extra: tuple[str, ...] = ()) -> Table:
    """Tasks as rows, one column per run in `found` (label -> setting metrics)."""
    columns = {label: success_values(m, setting, tasks) for label, m in found.items()}
    rows, chart = [], {}
    for i, task in enumerate(tasks + ["Avg."]):
        rows.append([task, *(cell(values[i]) for values in columns.values())])
    for label, values in columns.items():
        _chart_row(chart, tasks + ["Avg."], "", label, values)
    return Table(name, title, [first, *found, *extra], rows, chart, note=INTERVAL_NOTE)


TARGET_GOALS_NOTE = (" Here only the goal image names the target: an editor that reads the first frame and the "
                     "instruction cannot know it, so the goal sources are the GT goal and its degraded copy, beside "
                     "the editor's goals of the main results.")


def goal_quality(runs, backbone, benchmark, setting, tasks, seed, sources: list[str] | None = None,
                 differences: list[tuple[str, str]] = GOAL_DIFFERENCES, name: str = "ablation_goal_quality",
                 note: str = "") -> Table:
    """GIFT with each goal source (`sources`, in GOAL_COLUMNS order; all by default), then each a − b of
    `differences` (paired by seed): by default what filtering the editor's candidates buys, and how far the
    editor's goals are from the GT upper bound."""
    labels = dict(GOAL_COLUMNS)
    found = {s: find_run(runs, backbone, "gift", benchmark, setting, s, seed) for s in labels
             if sources is None or s in sources}
    title = (f"GIFT success (%) under varying goal quality ({backbone} on {benchmark}, {SETTING_NAMES[setting]}; "
             "injector fixed)")
    differences = {f"{labels[a]} − {labels[b]}": difference_values(found[a], found[b], setting, tasks)
                   for a, b in differences}
    table = _columns_table(name, title, {labels[s]: m for s, m in found.items()}, setting,
                           tasks, "Task", tuple(differences))
    for i, row in enumerate(table.rows):
        row.extend(cell(values[i], signed=True) for values in differences.values())
    return replace(table, note=table.note + note)


def target_goal_quality(runs, backbone, benchmark, setting, tasks, seed, sources: list[str]) -> Table:
    """goal_quality where the ablations run (ablations.goal_sources): GT and `sources`, then GT minus each;
    on a GOAL_SPECIFIED_BENCHMARKS benchmark its note says why those are the sources."""
    others = [s for s, _ in GOAL_COLUMNS if s in sources and s != "gt"]
    return goal_quality(runs, backbone, benchmark, setting, tasks, seed, sources=[*others, "gt"],
                        differences=[("gt", s) for s in others], name=f"ablation_goal_quality_{benchmark}",
                        note=TARGET_GOALS_NOTE if benchmark in GOAL_SPECIFIED_BENCHMARKS else "")


def seed_robustness(runs, backbone, benchmark, setting, tasks, source, seeds: list[int]) -> Table:
    """Per seed the success with its interval; the spread over seeds is the population std (numpy ddof=0),
    the convention of the paper's ± values."""
    found = {f"Seed {s}": find_run(runs, backbone, "gift", benchmark, setting, source, s) for s in seeds}
    title = (f"Robustness to editing seeds ({backbone} on {benchmark}, {SETTING_NAMES[setting]}, `{source}` goals): "
             "success (%)")
    table = _columns_table("seed_robustness", title, found, setting, tasks, "Task",
                           ("Mean ± Std (population, ddof=0)",))
    for row, task in zip(table.rows, tasks + ["Avg."]):
        values = [(_task_mean(m, tasks) if task == "Avg." else m["success"].get(task)) if m else None
                  for m in found.values()]
        present = 100.0 * np.array([v for v in values if v is not None])
        row.append(f"{present.mean():.1f} ± {present.std(ddof=0):.1f}" if len(present) > 1 else "n/a")
    return table


def overhead(runs: dict, finetunes: dict[str, dict], goal_stats: dict, backbones: list[str], benchmark: str,
             setting: str, source: str, seed: int, editor_source: str) -> Table:
    """The paper's system-overhead table from measured numbers: params, latency, edit time, episode cost.

    Steps and step times come from the main results' runs; the edit time is `editor_source`'s measured
    `seconds_per_goal`. Without it the edit and the overhead read n/a (never an overhead with edit 0)."""
    edit = goal_stats.get(f"{editor_source}-{seed}", {}).get("seconds_per_goal")
    edit = edit if edit is not None and edit > 0 else None
    header = ["Model", "Params (base+GIFT)", "Trainable", "Step time (base+GIFT)", "Edit", "Steps (B / G)",
              "Ep. cost (B / G)", "Overhead"]
    rows, chart = [], {}
    for backbone in backbones:
        base = find_run(runs, backbone, "base", benchmark, setting, source, seed)
        gift = find_run(runs, backbone, "gift", benchmark, setting, source, seed)
        tune = finetunes.get(f"{benchmark}-{backbone}-gift", {})
        if not (base and gift):
            rows.append([backbone] + ["n/a"] * (len(header) - 1))
            continue
        base_cost = base["episode_seconds"]
        gift_cost = None if edit is None else gift["episode_seconds"] + edit
        extra_ms = gift["step_latency_ms"] - base["step_latency_ms"]
        rows.append([
            backbone,
            f"{_count(tune.get('params_base'))}+{_count(tune.get('params_extra'))}",
            _count(tune.get("params_trainable")),
            f"{base['step_latency_ms']:.1f}ms{extra_ms:+.1f}ms",
            "n/a" if edit is None else f"{edit:.2f}s",
            f"{base['mean_episode_length']:.1f} / {gift['mean_episode_length']:.1f}",
            f"{base_cost:.2f}s / " + ("n/a" if gift_cost is None else f"{gift_cost:.2f}s"),
            "n/a" if gift_cost is None else f"{100.0 * (gift_cost / base_cost - 1.0):+.1f}%",
        ])
        chart.setdefault("episode cost", {}).setdefault(backbone, {})["base"] = base_cost
        if gift_cost is not None:
            chart["episode cost"][backbone]["GIFT (incl. edit)"] = gift_cost
    title = (f"System-level overhead ({benchmark}, {SETTING_NAMES[setting]}; CPU; edit = `{editor_source}` "
             "seconds per goal, a one-time cost per episode)")
    return Table("overhead", title, header, rows, chart, ylabel="seconds per episode", scale=1.0)


def interval_cell(value: dict | None, scale: float = 1.0, digits: int = 1) -> str:
    """`12.3 [10.1, 14.5]` from a stored interval {estimate, low, high}; n/a when missing or undefined."""
    if not value or value.get("estimate") is None or not np.isfinite(value["estimate"]):
        return "n/a"
    f = f"{{:.{digits}f}}"
    return f"{f.format(scale * value['estimate'])} [{f.format(scale * value['low'])}, {f.format(scale * value['high'])}]"


def edit_quality_table(quality: dict) -> Table:
    """Appearance (PSNR, SSIM, cosine), placement (gift_core.quality: centroid errors in px, within tolerance,
    moved object) and the functional score of each goal source, with 95% intervals over held-out triples."""
    rows, chart, tolerance = [], {}, None
    for source, _label in GOAL_COLUMNS:
        if source not in quality:
            continue
        q = quality[source]
        place = q.get("placement") or {}
        tolerance = place.get("tolerance_px", tolerance)
        rows.append([source, f"{q['psnr']:.2f}", f"{q['ssim']:.3f}", f"{q['feature_cosine']:.3f}",
                     interval_cell(place.get("named_error")), interval_cell(place.get("other_error")),
                     interval_cell(place.get("task_mean_error")), interval_cell(place.get("within_tolerance"), 100.0),
                     interval_cell(place.get("moved_named"), 100.0),
                     "n/a" if place.get("found") is None else f"{100.0 * place['found']:.0f}",
                     interval_cell(q.get("functional"), digits=2)])
        chart.setdefault("SSIM", {}).setdefault("", {})[source] = q["ssim"]
        chart.setdefault("MobileNetV2 cosine", {}).setdefault("", {})[source] = q["feature_cosine"]
        if place.get("within_tolerance"):
            within = place["within_tolerance"]
            chart.setdefault("within tolerance", {}).setdefault("", {})[source] = Interval(
                within["estimate"], within["low"], within["high"])
    note = ("Placement: tabletop objects segmented by their scene colour (gift_core/quality.py); centroid errors in "
            "pixels against the GT goal's, the named object (the one the instruction moves) and the others; task "
            "mean = mean over tasks; within tolerance = every object within "
            f"{'n/a' if tolerance is None else f'{tolerance:g}'} px; moved named = move_near / stack goals whose "
            "most-moved object is the named one; objects found = GT-visible objects segmented in the goal (a missing one "
            "counts as the image side). Functional = (err_shuffled - err_source) / (err_shuffled - err_gt) "
            "of the GIFT policy's held-out action error (1: the GT goal's information, 0: a random same-task goal's). "
            "[95% bootstrap intervals over held-out triples; Wilson for moved named.]")
    return Table("edit_quality", "Goal quality against the GT goal on the held-out split",
                 ["Source", "PSNR (dB)", "SSIM", "MobileNetV2 cosine", "Named-object error (px)",
                  "Other-object error (px)", "Task-mean error (px)", "Within tolerance (%)", "Moved named (%)",
                  "Objects found (%)", "Functional"], rows, chart, ylabel="score", scale=1.0, note=note)


def goal_information(results: list[dict]) -> Table:
    """Held-out action error of each goal-using policy with the true, a shuffled and a no-information goal
    (gift_core.goal_info); `results` are the goal_info metrics files."""
    header = ["Benchmark", "Backbone", "Policy", "True goal", "Shuffled goal", "No-info goal (F_g = F_t)",
              "Shuffled / true", "Episodes"]
    rows, chart = [], {}
    for r in results:
        for policy, e in r["policies"].items():
            interval = e.get("ratios", {}).get("shuffled_over_true")
            if interval:
                ratio = interval_cell(interval, digits=3)
            else:   # a result written before goal_info kept its intervals
                ratio = f"{e['shuffled'] / e['true']:.3f}" if e["true"] > 0 else "n/a"
            rows.append([r["benchmark"], r["backbone"], policy, f"{e['true']:.4f}", f"{e['shuffled']:.4f}",
                         f"{e['no_info']:.4f}", ratio, str(r["episodes"])])
            group = chart.setdefault(f"{r['benchmark']} {policy}", {}).setdefault(r["backbone"], {})
            group.update({"true goal": e["true"], "shuffled goal": e["shuffled"], "no-info goal": e["no_info"]})
    metrics = "; ".join(dict.fromkeys(f"{r['backbone']}: {r['metric']}" for r in results))   # per family
    note = (f"Normalised L1 action error on the held-out split ({metrics}); "
            "one fixed noise seed for every goal condition, so the columns are paired. A policy that reads its "
            "goal has true < shuffled. Shuffled / true: frame-weighted, with its 95% bootstrap interval over "
            "episodes (resampled within task).")
    return Table("goal_information", "Goal information: held-out action error with true / shuffled / no goal",
                 header, rows, chart, ylabel="normalised L1 action error", scale=1.0, note=note)


def _count(n) -> str:
    if n is None:
        return "n/a"
    return f"{n / 1e6:.2f}M" if n >= 1e5 else f"{n / 1e3:.1f}k"


def bar_chart(table: Table, path: Path) -> Path | None:
    """One panel per chart panel (task); inside it, bars grouped by `group` (backbone) and coloured by series
    (policy), with 95% interval error bars. Saved as PNG and as SVG beside it."""
    if not table.chart:
        return None
    panels = list(table.chart)
    series = list(dict.fromkeys(s for groups in table.chart.values() for bars in groups.values() for s in bars))
    colours = {s: plt.get_cmap("tab10")(i % 10) for i, s in enumerate(series)}
    columns = min(5, len(panels))
    rows = -(-len(panels) // columns)
    fig_width = max(6.0, 2.9 * columns)
    fig, axes = plt.subplots(rows, columns, figsize=(fig_width, 2.6 * rows + 0.8), squeeze=False,
                             sharey=True, layout="constrained")
    for ax, panel in zip(axes.flat, panels):
        groups = table.chart[panel]
        width = 0.8 / len(series)
        for i, name in enumerate(series):
            xs, heights, errors = [], [], [[], []]
            for j, bars in enumerate(groups.values()):
                value = bars.get(name)
                if value is None:
                    continue
                estimate = value.estimate if isinstance(value, Interval) else value
                low, high = (value.low, value.high) if isinstance(value, Interval) else (estimate, estimate)
                xs.append(j + (i - (len(series) - 1) / 2) * width)
                heights.append(table.scale * estimate)
                # a bootstrap percentile bound can sit a rounding error past the estimate
                errors[0].append(table.scale * max(estimate - low, 0.0))
                errors[1].append(table.scale * max(high - estimate, 0.0))
            has_interval = any(isinstance(bars.get(name), Interval) for bars in groups.values())
            ax.bar(xs, heights, width, color=colours[name], yerr=errors if has_interval else None, capsize=2,
                   error_kw={"elinewidth": 0.8}, label=name)
        ax.set_xticks(range(len(groups)), list(groups), fontsize=7)
        ax.set_title(panel, fontsize=9)
        ax.tick_params(axis="y", labelsize=7)
        if table.signed:
            ax.axhline(0.0, color="black", linewidth=0.6)
        elif table.scale == 100.0:
            ax.set_ylim(0, 100)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    for ax in axes[:, 0]:
        ax.set_ylabel(table.ylabel, fontsize=8)
    handles = [plt.Rectangle((0, 0), 1, 1, color=colours[s]) for s in series]
    fig.legend(handles, series, loc="outside lower center", ncol=min(len(series), 4), fontsize=8, frameon=False)
    fig.suptitle(_wrap(table.title, int(13 * fig_width)), fontsize=10)
    write_file(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png", bbox_inches="tight"))
    write_file(path.with_suffix(".svg"), lambda tmp: fig.savefig(tmp, format="svg", bbox_inches="tight"))
    plt.close(fig)
    return path


def _wrap(text: str, width: int) -> str:
    return "\n".join(textwrap.wrap(text, width))


# Task groups of the goal-information summary: where only the goal image names the target, and where the
# instruction leaves it open (which object moves, where the drawn target is) so a goal image shows it.
GOAL_TASK_GROUPS = {"goal_specified": ("place_at_goal",),
                    "goal_dependent": ("move_near", "stack", "reach-v3", "push-v3")}


def goal_dependent_average(results: list[dict]) -> dict:
    """Per backbone and goal-using policy: shuffled / true held-out action error averaged over the
    goal-dependent tasks of every benchmark that holds them (not a GOAL_SPECIFIED_BENCHMARKS one), each task
    once, with its 95% bootstrap interval over episodes (stats.mean_ratio_interval); `results` are goal_info
    metrics files. Issue #21's 1.10 is set on this average over move_near, stack, reach-v3 and push-v3.
    {backbone: {policy: {"estimate", "low", "high", "episodes", "tasks": ["tabletop/move_near", ...]}}}."""
    pooled: dict = {}
    for r in results:
        if r["benchmark"] in GOAL_SPECIFIED_BENCHMARKS:
            continue
        for policy, e in r["policies"].items():
            if "episode_errors" not in e:
                continue
            part = pooled.setdefault(r["backbone"], {}).setdefault(policy, {"shuffled": [], "true": [], "tasks": []})
            for task, shuffled, true in zip(e["episode_tasks"], e["episode_errors"]["shuffled"],
                                            e["episode_errors"]["true"]):
                if task in GOAL_TASK_GROUPS["goal_dependent"]:
                    part["shuffled"].append(shuffled)
                    part["true"].append(true)
                    part["tasks"].append(f"{r['benchmark']}/{task}")
    out: dict = {}
    for backbone, policies in pooled.items():
        for policy, part in policies.items():
            if part["tasks"]:
                interval = stats.mean_ratio_interval(part["shuffled"], part["true"], part["tasks"])
                out.setdefault(backbone, {})[policy] = {
                    "estimate": round(interval.estimate, 4), "low": round(interval.low, 4),
                    "high": round(interval.high, 4), "episodes": len(part["tasks"]),
                    "tasks": sorted(set(part["tasks"]))}
    return out


def goal_dependent_table(average: dict) -> Table:
    """goal_dependent_average as a table: one row per backbone and policy."""
    rows = [[backbone, policy, ", ".join(v["tasks"]), interval_cell(v, digits=3), str(v["episodes"])]
            for backbone, policies in average.items() for policy, v in policies.items()]
    chart = {"goal-dependent tasks": {backbone: {policy: Interval(v["estimate"], v["low"], v["high"])
                                                 for policy, v in policies.items()}
                                      for backbone, policies in average.items()}}
    note = ("Shuffled / true held-out action error of each goal-dependent task (the instruction leaves open which "
            "object or where; a goal image shows it), averaged over those tasks, each once, with its 95% bootstrap "
            "interval over episodes (resampled within task). 1.0: the goal is ignored.")
    return Table("goal_information_goal_dependent",
                 "Goal information on the goal-dependent tasks, averaged over benchmarks", ["Backbone", "Policy",
                 "Tasks", "Mean shuffled / true", "Episodes"], rows, chart, ylabel="shuffled / true", scale=1.0,
                 note=note)


def training_runs_goal_information(results: list[dict], training_seeds: list[int]) -> Table:
    """Does GIFT read its goal in each training run? Shuffled / true held-out action error of `gift` in the main
    run (`training_seeds[0]`) and of `gift-seedK` in each extra run, on each benchmark's goal-reading tasks (its
    goal-specified or goal-dependent ones where it holds them, else all); `results` are goal_info metrics files
    of both kinds. Beside the training-runs tables: a run whose success gain differs may differ here too."""
    header = ["Benchmark", "Backbone", "Tasks", *(f"run seed {s}: shuffled / true" for s in training_seeds)]
    found: dict = {}
    for r in results:
        seed = r.get("training_seed", training_seeds[0])   # a main-run file written before the key
        if seed not in training_seeds:
            continue
        policy = trained_variant("gift", None if seed == training_seeds[0] else seed)
        if "episode_errors" in r["policies"].get(policy, {}):
            found[(r["benchmark"], r["backbone"], seed)] = goal_information_summary(r["policies"][policy],
                                                                                    r["benchmark"])
    rows, chart = [], {}
    for benchmark, backbone in dict.fromkeys((b, bb) for b, bb, _ in found):
        summaries = [found.get((benchmark, backbone, s)) for s in training_seeds]
        held = {g for summary in summaries if summary for g in summary}
        group = next(g for g in ("goal_specified", "goal_dependent", "all") if g in held)
        values = [summary.get(group) if summary else None for summary in summaries]
        rows.append([benchmark, backbone, group, *(interval_cell(v, digits=3) for v in values)])
        for seed, v in zip(training_seeds, values):
            if v:
                _chart_row(chart, [f"{benchmark} {group}"], backbone, f"run seed {seed}",
                           [Interval(v["estimate"], v["low"], v["high"])])
    note = ("Shuffled / true held-out action error of GIFT (gift_core.goal_info), with its 95% bootstrap interval "
            "over episodes (resampled within task); 1.0: the goal is ignored. Each run fine-tunes GIFT again from "
            "the same base (extra_training_seeds).")
    return Table("training_runs_goal_information", "Training runs: does GIFT read its goal in each run?",
                 header, rows, chart, ylabel="shuffled / true", scale=1.0, note=note)


def goal_information_summary(result: dict, benchmark: str) -> dict:
    """Shuffled / true held-out action error of one goal_info policy result on `benchmark`, with its 95%
    bootstrap interval over episodes, for all its tasks and for each GOAL_TASK_GROUPS group it holds (on a
    GOAL_SPECIFIED_BENCHMARKS benchmark every task is goal-specified):
    {"all": {"estimate", "low", "high", "episodes"}, "goal_specified": ...}."""
    from gift_core.stats import ratio_interval

    tasks = result["episode_tasks"]
    shuffled, true = np.asarray(result["episode_errors"]["shuffled"]), np.asarray(result["episode_errors"]["true"])
    groups = {"all": tasks, **({"goal_specified": tasks} if benchmark in GOAL_SPECIFIED_BENCHMARKS
                               else GOAL_TASK_GROUPS)}
    out = {}
    for group, members in groups.items():
        keep = [i for i, t in enumerate(tasks) if t in members]
        if keep:
            interval = ratio_interval(shuffled[keep], true[keep], [tasks[i] for i in keep])
            out[group] = {"estimate": round(interval.estimate, 4), "low": round(interval.low, 4),
                          "high": round(interval.high, 4), "episodes": len(keep)}
    return out
