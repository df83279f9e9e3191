"""Stage report: paper-layout Markdown tables and bar charts from the stages' metrics files."""

from __future__ import annotations

import json
from pathlib import Path

import mlflow
from prefect import task

from gift_core import paths, report
from gift_core.atomic import write_file
from gift_core.config import Params, setting_initials
from tasks.tracking import provenance, stage_run

TABLES = paths.REPORTS / "tables"
FIGURES = paths.REPORTS / "figures"
SUMMARY = paths.METRICS / "summary"   # git-tracked DVC metrics: `dvc metrics diff`, `dvc exp show` compare them
PROVENANCE = SUMMARY / "provenance.json"   # the commit and CPU the summaries came from: a row of their own


def _read_dir(directory: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in sorted(Path(directory).glob("*.json"))}


def produced_files(directory: Path) -> dict[str, str]:
    """The files in `directory` that a stage of the current dvc.yaml writes (DVC resolves its templates against
    params.yaml): {file name: the stage's name without its item, e.g. `goal_info`}."""
    from dvc.repo import Repo

    with Repo() as repo:
        return {Path(out.def_path).name: stage.name.split("@")[0] for stage in repo.index.stages
                for out in stage.outs if Path(out.def_path).parent == Path(directory)}


def load_evaluations(params: Params) -> report.Evaluations:
    """The test-seed runs that the current dvc.yaml's evaluation stages write; anything else is left out."""
    directory = paths.METRICS / "evaluate"
    offset = params.seed_offset_of("evaluation")
    return report.load_evaluations(directory, set(produced_files(directory)), "evaluation",
                                   range(offset, offset + params.evaluate.trials_per_task))


def load_goal_info(stage: str = "goal_info") -> tuple[list[dict], dict[str, str]]:
    """The goal_info results that the current dvc.yaml's `stage` stages write (goal_info: the main run's, which
    the tables and the summaries both read; goal_info_training_run: the extra training runs'), and the files
    no stage writes (a dropped backbone's, say) with the reason."""
    directory = paths.METRICS / "goal_info"
    files = sorted(directory.glob("*.json"))
    produced = produced_files(directory) if files else {}
    results = [json.loads(path.read_text()) for path in files if produced.get(path.name) == stage]
    return results, {path.name: report.NOT_WRITTEN for path in files if path.name not in produced}


def build_tables(params: Params, runs: dict, goal_info: list[dict] | None = None) -> list[report.Table]:
    """Every report table; `goal_info`: load_goal_info's results (default: loaded here)."""
    seed, source, ab, quality = params.goals.seed, params.evaluate.goal_source, params.ablations, params.goal_quality
    tasks = params.benchmarks[ab.benchmark].task_families
    quality_tasks = params.benchmarks[quality.benchmark].task_families
    tables = [report.main_results(runs, params.backbones, params.evaluate.policies, b, params.settings_of(b),
                                  params.benchmarks[b].task_families, source, seed)
              for b in params.evaluate.benchmarks]
    if params.extra_training_seeds:   # GIFT - twin per training run, and pooled
        tables += [report.training_runs(runs, params.backbones, b, params.settings_of(b),
                                        params.benchmarks[b].task_families, source, seed,
                                        [params.seed, *params.extra_training_seeds])
                   for b in params.evaluate.benchmarks]
    tables += [
        report.injection_ablation(runs, ab.backbone, ab.benchmark, ab.setting, tasks, source, seed),
        report.modality_ablation(runs, ab.backbone, ab.benchmark, ab.setting, tasks, source, seed,
                                 report.finetune_budget(params.finetune_of(ab.benchmark))),
        report.goal_quality(runs, quality.backbone, quality.benchmark, quality.setting, quality_tasks, seed),
        *([report.target_goal_quality(runs, ab.backbone, ab.benchmark, ab.setting, tasks, seed,
                                      [*ab.goal_sources, *params.evaluate.extra_goal_sources])]
          if ab.goal_sources else []),
        report.seed_robustness(runs, quality.backbone, quality.benchmark, quality.setting, quality_tasks,
                               params.goals.seed_source, [seed, *params.goals.extra_seeds]),
        report.overhead(runs, _read_dir(paths.METRICS / "finetune"), _read_dir(paths.METRICS / "goals"),
                        params.backbones, quality.benchmark, quality.setting, source, seed,
                        params.goals.seed_source),
    ]
    goal_info = load_goal_info()[0] if goal_info is None else goal_info
    if goal_info:
        tables.append(report.goal_information(goal_info))
        if average := report.goal_dependent_average(goal_info):
            tables.append(report.goal_dependent_table(average))
    if params.extra_training_seeds and (reruns := load_goal_info("goal_info_training_run")[0]):
        tables.append(report.training_runs_goal_information(goal_info + reruns,
                                                            [params.seed, *params.extra_training_seeds]))
    quality = paths.METRICS / "edit_quality" / "quality.json"
    if quality.exists():
        tables.append(report.edit_quality_table(json.loads(quality.read_text())))
    return tables


def write_summary(params: Params, runs: dict, goal_info: list[dict] | None = None) -> list[Path]:
    """The headline numbers, one small file per benchmark and backbone: the main results' success mean of
    each policy in each setting ({policy: {"VM": mean, "VA": mean}}), so `dvc metrics show` is a few short rows;
    and the goal-information ratio ({"goal_information": {policy: {group: {estimate, low, high}}}}); and
    goal_dependent.json, that ratio averaged over the goal-dependent tasks of all benchmarks, per backbone.
    The runs are those of the main table (report.find_run), and `goal_info` the tables' (load_goal_info's
    results; default: loaded here), so the two agree."""
    source, seed = params.evaluate.goal_source, params.goals.seed
    SUMMARY.mkdir(parents=True, exist_ok=True)
    goal_info = {(result["benchmark"], result["backbone"]): result
                 for result in (load_goal_info()[0] if goal_info is None else goal_info)}
    written = []
    for benchmark in params.evaluate.benchmarks:
        for backbone in params.backbones:
            summary = {policy: {setting_initials(setting): round(m["success_mean"], 4)
                                for setting in params.settings_of(benchmark)
                                if (m := report.find_run(runs, backbone, policy, benchmark, setting, source, seed))}
                       for policy in params.evaluate.policies}
            if info := goal_info.get((benchmark, backbone)):   # shuffled / true, per goal-using policy and group
                summary["goal_information"] = {policy: report.goal_information_summary(result, benchmark)
                                               for policy, result in info["policies"].items()
                                               if "episode_errors" in result}
            path = SUMMARY / f"{benchmark}-{backbone}.json"
            write_file(path, json.dumps(summary, indent=1, sort_keys=True) + "\n")
            written.append(path)
    if average := report.goal_dependent_average(list(goal_info.values())):   # across benchmarks (#21's 1.10)
        average = {backbone: {policy: {k: v for k, v in value.items() if k != "tasks"}
                              for policy, value in policies.items()} for backbone, policies in average.items()}
        path = SUMMARY / "goal_dependent.json"
        write_file(path, json.dumps({"goal_information": average}, indent=1, sort_keys=True) + "\n")
        written.append(path)
    return written


def training_precisions() -> dict[str, str]:
    """The precision(s) the pretrain and finetune stages recorded in their metrics, e.g. `bfloat16`, `none`
    (strings, which `dvc metrics diff` compares; it leaves lists out)."""
    def recorded(stage: str) -> str:
        found = {json.loads(path.read_text()).get("precision") for path in (paths.METRICS / stage).glob("*.json")}
        return "+".join(sorted(found - {None})) or "none"
    return {stage: recorded(stage) for stage in ("pretrain", "finetune")}


def write_provenance(params: Params) -> Path:
    """The commit, CPU, training precisions and profile the summaries came from, beside them: `dvc metrics diff`
    names both runs'."""
    record = {**provenance(params, str(SUMMARY)), "training_precision": training_precisions()}
    write_file(PROVENANCE, json.dumps(record, indent=1, sort_keys=True) + "\n")
    return PROVENANCE


@task(name="report")
def report_stage(params: Params) -> dict:
    with stage_run(params, "report", "report"):
        TABLES.mkdir(parents=True, exist_ok=True)
        evaluations = load_evaluations(params)
        goal_info, goal_info_ignored = load_goal_info()   # once, for the tables and the summaries
        tables = build_tables(params, evaluations.runs, goal_info)
        not_read = {**{f"evaluate/{name}": why for name, why in evaluations.ignored.items()},
                    **{f"goal_info/{name}": why for name, why in goal_info_ignored.items()}}
        trials, offset = params.evaluate.trials_per_task, params.seed_offset_of("evaluation")
        intro = (f"# gift results ({params.profile} profile)\n\nEvery number comes from a metrics file written by "
                 f"a stage of the current dvc.yaml. Success rates use {trials} trials per task and setting, on the "
                 f"same test seeds for every policy ({offset}..{offset + trials - 1}); intervals are 95% (Wilson "
                 "per task, paired bootstrap over seeds for averages and differences).\n\n")
        for name, why in not_read.items():
            print(f"report: not read: metrics/{name} ({why})")
        for table in tables:
            write_file(TABLES / f"{table.name}.md", table.markdown())
            figure = report.bar_chart(table, FIGURES / f"{table.name}.png")
            if figure:
                mlflow.log_artifact(str(figure), "figures")
                mlflow.log_artifact(str(figure.with_suffix(".svg")), "figures")
        summary = TABLES / "README.md"
        write_file(summary, intro + "\n".join([*(t.markdown() for t in tables), report.ignored_note(not_read)]))
        mlflow.log_artifacts(str(TABLES), "tables")
        for path in [*write_summary(params, evaluations.runs, goal_info), write_provenance(params)]:
            mlflow.log_artifact(str(path), "summary")
        return {"tables": [t.name for t in tables], "not_read": sorted(not_read)}
