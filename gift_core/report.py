"""Paper-layout tables and bar charts, built only from the metrics files the stages wrote.

Evaluation metrics (metrics/evaluate/<backbone>-<policy>-<benchmark>-<source>-<seed>.json) hold backbone,
policy, benchmark, source, seed, trials_per_task and, per setting: success {task: rate}, success_mean,
episode_length {task: mean}, mean_episode_length, step_latency_ms, episode_seconds.
"""

from __future__ import annotations

import json
import statistics
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

SETTING_NAMES = {"visual_matching": "Visual Matching", "variant_aggregation": "Variant Aggregation"}
INJECTION_ROWS = [("base", "Base"), ("no_contrast", "GIFT w/o semantic contrast"), ("film", "GIFT w/ FiLM"),
                  ("cross_attn", "GIFT w/ cross-attention"), ("gift", "GIFT")]
MODALITY_ROWS = [("base", "V + L", "--"), ("gift", "V + L + G", "1"), ("no_language", "V + G", "1")]
GOAL_COLUMNS = [("degraded", "Degraded"), ("susie", "SuSIE"), ("turbo", "Turbo"), ("ours", "Ours"), ("gt", "GT Goal")]


@dataclass(frozen=True)
class Table:
    name: str
    title: str
    header: list[str]
    rows: list[list[str]]
    chart: dict[str, dict[str, float]]   # series -> {category: value}, drawn as grouped bars

    def markdown(self) -> str:
        lines = [f"### {self.title}", "", "| " + " | ".join(self.header) + " |",
                 "|" + "|".join(" --- " for _ in self.header) + "|"]
        lines += ["| " + " | ".join(row) + " |" for row in self.rows]
        return "\n".join(lines) + "\n"


def load_evaluations(metrics_dir: Path) -> dict[tuple, dict]:
    """(backbone, policy, benchmark, setting, source, seed) -> that setting's metrics."""
    runs = {}
    for path in sorted(Path(metrics_dir).glob("*.json")):
        m = json.loads(path.read_text())
        for setting, values in m["settings"].items():
            runs[(m["backbone"], m["policy"], m["benchmark"], setting, m["source"], int(m["seed"]))] = values
    return runs


def pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100.0 * value:.1f}"


def _find(runs: dict, backbone: str, policy: str, benchmark: str, setting: str, source: str, seed: int) -> dict | None:
    # base and baseline policies take no goal, so any source's run of them is the same policy
    if policy in ("base", "baseline"):
        for key, m in runs.items():
            if key[:4] == (backbone, policy, benchmark, setting):
                return m
        return None
    return runs.get((backbone, policy, benchmark, setting, source, seed))


def _task_row(label: str, m: dict | None, tasks: list[str]) -> tuple[list[str], dict[str, float]]:
    values = {t: m["success"].get(t) for t in tasks} if m else {}
    cells = [pct(values.get(t)) for t in tasks] + [pct(m["success_mean"] if m else None)]
    return [label, *cells], {t: v for t, v in values.items() if v is not None}


def main_results(runs: dict, backbones: list[str], policies: list[str], benchmark: str, settings: list[str],
                 tasks: list[str], source: str, seed: int) -> Table:
    labels = {"base": "{b}", "gift": "{b}+GIFT", "baseline": "{b}+1 epoch (no goal)"}
    header = ["Method"] + [f"{_abbrev(s)} {t}" for s in settings for t in tasks + ["Avg."]]
    rows, chart = [], {}
    for backbone in backbones:
        for policy in policies:
            label = labels.get(policy, "{b}+" + policy).format(b=backbone)
            cells = []
            for setting in settings:
                m = _find(runs, backbone, policy, benchmark, setting, source, seed)
                row, _ = _task_row(label, m, tasks)
                cells += row[1:]
                if m:
                    chart.setdefault(label, {})[_abbrev(setting)] = m["success_mean"]
            rows.append([label, *cells])
    title = f"Main results on {benchmark}: success rate (%) per task, goals from `{source}` (seed {seed})"
    return Table(f"main_{benchmark}", title, header, rows, chart)


def _abbrev(setting: str) -> str:
    return "VM" if setting == "visual_matching" else "VA"


def _variant_table(name: str, title: str, runs: dict, rows_spec: list[tuple[str, str]], backbone: str,
                   benchmark: str, setting: str, tasks: list[str], source: str, seed: int) -> Table:
    rows, chart = [], {}
    for policy, label in rows_spec:
        row, values = _task_row(label, _find(runs, backbone, policy, benchmark, setting, source, seed), tasks)
        rows.append(row)
        if values:
            chart[label] = values
    return Table(name, title, ["Method", *tasks, "Avg."], rows, chart)


def injection_ablation(runs, backbone, benchmark, setting, tasks, source, seed) -> Table:
    title = f"Injection ablation ({backbone}, {SETTING_NAMES[setting]}): success rate (%)"
    return _variant_table("ablation_injection", title, runs, INJECTION_ROWS, backbone, benchmark, setting,
                          tasks, source, seed)


def modality_ablation(runs, backbone, benchmark, setting, tasks, source, seed) -> Table:
    rows, chart = [], {}
    for policy, label, epochs in MODALITY_ROWS:
        row, values = _task_row(label, _find(runs, backbone, policy, benchmark, setting, source, seed), tasks)
        rows.append([row[0], epochs, *row[1:]])
        if values:
            chart[label] = values
    title = f"Input-modality ablation ({backbone}, {SETTING_NAMES[setting]}): success rate (%)"
    return Table("ablation_modality", title, ["Modalities", "Epochs", *tasks, "Avg."], rows, chart)


def goal_quality(runs, backbone, benchmark, setting, tasks, seed) -> Table:
    rows, chart = [], {}
    columns = [(s, label, _find(runs, backbone, "gift", benchmark, setting, s, seed)) for s, label in GOAL_COLUMNS]
    for task in tasks + ["Avg."]:
        cells = []
        for _, label, m in columns:
            value = (m["success_mean"] if task == "Avg." else m["success"].get(task)) if m else None
            cells.append(pct(value))
            if value is not None and task != "Avg.":
                chart.setdefault(label, {})[task] = value
        rows.append([task, *cells])
    title = f"GIFT success (%) under varying goal quality ({backbone}, {SETTING_NAMES[setting]}; injector fixed)"
    return Table("ablation_goal_quality", title, ["Task", *[c[1] for c in columns]], rows, chart)


def seed_robustness(runs, backbone, benchmark, setting, tasks, source, seeds: list[int]) -> Table:
    found = {s: _find(runs, backbone, "gift", benchmark, setting, source, s) for s in seeds}
    rows, chart = [], {}
    for task in tasks + ["Avg."]:
        values = [(m["success_mean"] if task == "Avg." else m["success"].get(task)) if m else None
                  for m in found.values()]
        present = [100.0 * v for v in values if v is not None]
        spread = (f"{statistics.mean(present):.1f} ± {statistics.stdev(present):.1f}" if len(present) > 1
                  else "n/a")
        rows.append([task, *[pct(v) for v in values], spread])
        for seed, value in zip(seeds, values):
            if value is not None and task != "Avg.":
                chart.setdefault(f"seed {seed}", {})[task] = value
    title = f"Robustness to editing seeds ({backbone}, {SETTING_NAMES[setting]}, `{source}` goals): success (%)"
    return Table("seed_robustness", title, ["Task", *[f"Seed {s}" for s in seeds], "Mean ± Std"], rows, chart)


def overhead(runs: dict, finetunes: dict[str, dict], goal_stats: dict, backbones: list[str], benchmark: str,
             setting: str, source: str, seed: int, editor_source: str) -> Table:
    """The paper's system-overhead table from measured numbers: params, latency, edit time, episode cost.

    Steps and step times come from the main results' runs; the edit time is `editor_source`'s per goal."""
    edit = goal_stats.get(f"{editor_source}-{seed}", {}).get("seconds_per_goal")
    header = ["Model", "Params (base+GIFT)", "Trainable", "Step time (base+GIFT)", "Edit", "Steps (B / G)",
              "Ep. cost (B / G)", "Overhead"]
    rows, chart = [], {}
    for backbone in backbones:
        base = _find(runs, backbone, "base", benchmark, setting, source, seed)
        gift = _find(runs, backbone, "gift", benchmark, setting, source, seed)
        tune = finetunes.get(f"{benchmark}-{backbone}-gift", {})
        if not (base and gift):
            rows.append([backbone] + ["n/a"] * (len(header) - 1))
            continue
        base_cost = base["episode_seconds"]
        gift_cost = gift["episode_seconds"] + (edit or 0.0)
        extra_ms = gift["step_latency_ms"] - base["step_latency_ms"]
        rows.append([
            backbone,
            f"{_count(tune.get('params_base'))}+{_count(tune.get('params_extra'))}",
            _count(tune.get("params_trainable")),
            f"{base['step_latency_ms']:.1f}ms{extra_ms:+.1f}ms",
            "n/a" if edit is None else f"{edit:.2f}s",
            f"{base['mean_episode_length']:.1f} / {gift['mean_episode_length']:.1f}",
            f"{base_cost:.2f}s / {gift_cost:.2f}s",
            f"{100.0 * (gift_cost / base_cost - 1.0):+.1f}%",
        ])
        chart.setdefault("base", {})[backbone] = base_cost
        chart.setdefault("GIFT (incl. edit)", {})[backbone] = gift_cost
    title = (f"System-level overhead ({benchmark}, {SETTING_NAMES[setting]}; CPU; edit = `{editor_source}` "
             "seconds per goal, a one-time cost per episode)")
    return Table("overhead", title, header, rows, chart)


def edit_quality_table(quality: dict) -> Table:
    rows, chart = [], {}
    for source, _label in GOAL_COLUMNS:
        if source in quality:
            q = quality[source]
            rows.append([source, f"{q['psnr']:.2f}", f"{q['ssim']:.3f}", f"{q['feature_cosine']:.3f}"])
            chart.setdefault("SSIM", {})[source] = q["ssim"]
            chart.setdefault("feature cosine", {})[source] = q["feature_cosine"]
    return Table("edit_quality", "Goal quality against the GT goal on the held-out split",
                 ["Source", "PSNR (dB)", "SSIM", "MobileNetV2 cosine"], rows, chart)


def _count(n) -> str:
    if n is None:
        return "n/a"
    return f"{n / 1e6:.2f}M" if n >= 1e5 else f"{n / 1e3:.1f}k"


def bar_chart(table: Table, path: Path, ylabel: str = "success rate") -> Path | None:
    if not table.chart:
        return None
    categories = list(dict.fromkeys(c for series in table.chart.values() for c in series))
    width = 0.8 / len(table.chart)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(categories) * max(1, len(table.chart)) / 2), 3.6))
    for i, (series, values) in enumerate(table.chart.items()):
        xs = [j + (i - (len(table.chart) - 1) / 2) * width for j in range(len(categories))]
        ax.bar(xs, [values.get(c, 0.0) for c in categories], width, label=series)
    ax.set_xticks(range(len(categories)), categories, rotation=20, ha="right")
    ax.set_ylabel(ylabel)
    ax.set_title(table.title, fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
