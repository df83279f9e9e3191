"""Stage report: paper-layout Markdown tables and bar charts from the stages' metrics files."""

from __future__ import annotations

import json
from pathlib import Path

import mlflow
from prefect import task

from gift_core import paths, report
from gift_core.atomic import write_file
from gift_core.config import Params
from tasks.tracking import stage_run

TABLES = paths.REPORTS / "tables"
FIGURES = paths.REPORTS / "figures"
SUMMARY = paths.METRICS / "summary"   # git-tracked DVC metrics: `dvc metrics diff`, `dvc exp show` compare them


def _read_dir(directory: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in sorted(Path(directory).glob("*.json"))}


def build_tables(params: Params) -> list[report.Table]:
    runs = report.load_evaluations(paths.METRICS / "evaluate")
    seed, source, ab = params.goals.seed, params.evaluate.goal_source, params.ablations
    tasks = params.benchmarks[ab.benchmark].task_families
    tables = [report.main_results(runs, params.backbones, params.evaluate.policies, b, params.settings_of(b),
                                  params.benchmarks[b].task_families, source, seed)
              for b in params.evaluate.benchmarks]
    tables += [
        report.injection_ablation(runs, ab.backbone, ab.benchmark, ab.setting, tasks, source, seed),
        report.modality_ablation(runs, ab.backbone, ab.benchmark, ab.setting, tasks, source, seed),
        report.goal_quality(runs, ab.backbone, ab.benchmark, ab.setting, tasks, seed),
        report.seed_robustness(runs, ab.backbone, ab.benchmark, ab.setting, tasks, params.goals.seed_source,
                               [seed, *params.goals.extra_seeds]),
        report.overhead(runs, _read_dir(paths.METRICS / "finetune"), _read_dir(paths.METRICS / "goals"),
                        params.backbones, ab.benchmark, params.evaluate.settings[0], source, seed,
                        params.goals.seed_source),
    ]
    goal_info = list(_read_dir(paths.METRICS / "goal_info").values())
    if goal_info:
        tables.append(report.goal_information(goal_info))
    quality = paths.METRICS / "edit_quality" / "quality.json"
    if quality.exists():
        tables.append(report.edit_quality_table(json.loads(quality.read_text())))
    return tables


def initials(setting: str) -> str:
    return "".join(word[0] for word in setting.split("_")).upper()   # visual_matching -> VM


def write_summary(params: Params) -> list[Path]:
    """The headline numbers, one small file per benchmark and backbone: the main results' success mean of
    each policy in each setting ({policy: {"VM": mean, "VA": mean}}), so `dvc metrics show` is a few short rows;
    and the goal-information ratio ({"goal_information": {policy: {group: {estimate, low, high}}}})."""
    runs = report.load_evaluations(paths.METRICS / "evaluate")
    source, seed = params.evaluate.goal_source, params.goals.seed
    SUMMARY.mkdir(parents=True, exist_ok=True)
    written = []
    for benchmark in params.evaluate.benchmarks:
        for backbone in params.backbones:
            summary = {policy: {initials(setting): round(runs[key]["success_mean"], 4)
                                for setting in params.settings_of(benchmark)
                                if (key := (backbone, policy, benchmark, setting, source, seed)) in runs}
                       for policy in params.evaluate.policies}
            info = paths.metrics_path("goal_info", f"{benchmark}-{backbone}")
            if info.exists():   # shuffled / true held-out action error, per goal-using policy and task group
                summary["goal_information"] = {policy: report.goal_information_summary(result) for policy, result
                                               in json.loads(info.read_text())["policies"].items()
                                               if "episode_errors" in result}
            path = SUMMARY / f"{benchmark}-{backbone}.json"
            write_file(path, json.dumps(summary, indent=1, sort_keys=True) + "\n")
            written.append(path)
    return written


@task(name="report")
def report_stage(params: Params) -> dict:
    with stage_run(params, "report", "report"):
        TABLES.mkdir(parents=True, exist_ok=True)
        tables = build_tables(params)
        trials = params.evaluate.trials_per_task
        intro = (f"# gift results ({params.profile} profile)\n\nEvery number comes from a metrics file written by "
                 f"a pipeline stage. Success rates use {trials} trials per task and setting, on the same seeds for "
                 "every policy; intervals are 95% (Wilson per task, paired bootstrap over seeds for averages "
                 "and differences).\n\n")
        for table in tables:
            write_file(TABLES / f"{table.name}.md", table.markdown())
            figure = report.bar_chart(table, FIGURES / f"{table.name}.png")
            if figure:
                mlflow.log_artifact(str(figure), "figures")
                mlflow.log_artifact(str(figure.with_suffix(".svg")), "figures")
        summary = TABLES / "README.md"
        write_file(summary, intro + "\n".join(t.markdown() for t in tables))
        mlflow.log_artifacts(str(TABLES), "tables")
        for path in write_summary(params):
            mlflow.log_artifact(str(path), "summary")
        return {"tables": [t.name for t in tables]}
