"""The `gift` command: run one stage (what dvc.yaml calls), show the setup, run the whole pipeline."""

from __future__ import annotations

import importlib
import json
import os
import signal
import subprocess
import sys
from typing import Optional

import typer

from gift_core.config import ConfigError, load_params

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__)

# stage name -> "module:function". Each function takes (params, **stage options).
STAGES = {
    "make_dataset": "tasks.make_dataset:make_dataset",
    "split": "tasks.split:split",
    "features": "tasks.features:features",
    "editor_pretrain": "tasks.editor:editor_pretrain",
    "editor_lora": "tasks.editor:editor_lora",
    "editor_susie": "tasks.editor:editor_susie",
    "goals": "tasks.goals:goals",
    "edit_quality": "tasks.goals:edit_quality",
    "pretrain": "tasks.policy:pretrain",
    "finetune": "tasks.policy:finetune",
    "evaluate": "tasks.evaluate:evaluate",
    "report": "tasks.report:report_stage",
}


def _load(params_file: Optional[str], profile: Optional[str]):
    try:
        return load_params(params_file, profile)
    except ConfigError as error:
        typer.secho(str(error), fg="red", err=True)
        raise typer.Exit(2)


def stage_function(name: str):
    if name not in STAGES:
        raise typer.BadParameter(f"unknown stage {name!r}; stages: {sorted(STAGES)}")
    module, function = STAGES[name].split(":")
    task = getattr(importlib.import_module(module), function)
    return getattr(task, "fn", task)  # the Prefect task's plain body: DVC runs it with no Prefect API


def _limit_threads() -> None:
    """One torch thread per process by default ($GIFT_TORCH_THREADS): rollouts already run one process per
    core, and on a shared machine two threads per process ran the editor tens of times slower."""
    import torch

    torch.set_num_threads(int(os.environ.get("GIFT_TORCH_THREADS", "1")))


def _exit_on_sigterm() -> None:
    """SIGTERM (a killed `dvc repro`, a cancelled Prefect run) becomes SystemExit, so the exit handlers run:
    multiprocessing's terminates the rollout workers instead of leaving them orphaned, MLflow ends the run."""
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))


@app.command("run-stage")
def run_stage(
    name: str = typer.Argument(..., help=f"one of: {', '.join(STAGES)}"),
    backbone: Optional[str] = typer.Option(None),
    variant: Optional[str] = typer.Option(None),
    benchmark: Optional[str] = typer.Option(None),
    setting: Optional[str] = typer.Option(None),
    source: Optional[str] = typer.Option(None),
    seed: Optional[int] = typer.Option(None),
    seeds: Optional[str] = typer.Option(None, help="evaluate: `evaluation` (default) or `validation` seeds"),
    params_file: Optional[str] = typer.Option(None, "--params", help="params.yaml to load (default: ./params.yaml)"),
    profile: Optional[str] = typer.Option(None, help="overlay profiles/<name>.yaml (default: $GIFT_PROFILE)"),
):
    """Run one pipeline stage (dvc.yaml's commands call this)."""
    function = stage_function(name)
    params = _load(params_file, profile)
    _limit_threads()
    _exit_on_sigterm()
    options = {k: v for k, v in dict(backbone=backbone, variant=variant, benchmark=benchmark, setting=setting,
                                     source=source, seed=seed, seeds=seeds).items() if v is not None}
    try:
        result = function(params, **options)
    except (ValueError, FileNotFoundError, RuntimeError) as error:
        typer.secho(f"stage {name} failed: {error}", fg="red", err=True)
        raise typer.Exit(1)
    if result is not None:
        typer.echo(json.dumps(result, indent=1, default=str)[:4000])


@app.command()
def info(params_file: Optional[str] = typer.Option(None, "--params"), profile: Optional[str] = typer.Option(None)):
    """Show versions, the validated params and the stages."""
    import mujoco
    import torch

    params = _load(params_file, profile)
    typer.echo(f"gift profile={params.profile} params_hash={params.hash()}")
    typer.echo(f"python {sys.version.split()[0]}  torch {torch.__version__}  mujoco {mujoco.__version__}  "
               f"MUJOCO_GL={os.environ.get('MUJOCO_GL', '(unset)')}")
    typer.echo(f"backbones: {', '.join(params.backbones)}")
    for name, bench in params.benchmarks.items():
        typer.echo(f"benchmark {name}: {len(bench.task_families)} task families x {bench.episodes_per_task} demos, "
                   f"evaluated in {', '.join(params.settings_of(name))}")
    typer.echo(f"evaluated on: {', '.join(params.evaluate.benchmarks)}")
    typer.echo(f"tracking: {params.tracking.uri}")
    typer.echo(f"stages: {', '.join(STAGES)}")


@app.command("use-profile")
def use_profile(name: str, out: str = typer.Option("params.yaml", help="where to write the merged params")):
    """Write params.yaml merged with profiles/NAME.yaml, so `dvc repro` runs that profile."""
    import yaml

    from gift_core.config import deep_merge, profile_path, read_yaml, validate_params
    from pathlib import Path

    merged = deep_merge(read_yaml(Path("params.yaml")), read_yaml(profile_path(name, Path.cwd())))
    validate_params(merged, f"params.yaml + profiles/{name}.yaml")
    Path(out).write_text(f"# params.yaml merged with profiles/{name}.yaml by `gift use-profile`\n"
                         + yaml.safe_dump(merged, sort_keys=False))
    typer.echo(f"wrote {out} (profile {name})")


@app.command()
def pipeline(
    targets: list[str] = typer.Argument(None, help="dvc targets (default: everything)"),
    profile: Optional[str] = typer.Option(None),
    force: bool = typer.Option(False, help="pass --force to dvc repro"),
):
    """`dvc repro` inside one MLflow parent run (every stage run nests under it) and one Prefect server."""
    from tasks.prefect_server import local_server
    from tasks.tracking import pipeline_run

    params = _load(None, profile)
    with local_server(), pipeline_run(params, f"pipeline-{params.profile}"):
        command = ["dvc", "repro", *(["--force"] if force else []), *(targets or [])]
        code = call_process_group(command)
    raise typer.Exit(code)


def call_process_group(command: list[str]) -> int:
    """Run `command` in its own process group; SIGTERM / SIGINT to us goes to the whole group (dvc, the
    stage process, its rollout workers), so a stopped pipeline leaves nothing running."""
    process = subprocess.Popen(command, start_new_session=True)

    def forward(signum, frame):
        try:
            os.killpg(process.pid, signum)
        except ProcessLookupError:   # the group has already exited
            pass

    previous = {sig: signal.signal(sig, forward) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        return process.wait()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@app.command()
def timing(params_file: Optional[str] = typer.Option(None, "--params")):
    """Where the last pipeline run's time went: wall seconds per stage, from its MLflow run tree."""
    from collections import defaultdict

    from mlflow.tracking import MlflowClient

    params = _load(params_file, None)
    client = MlflowClient(tracking_uri=params.tracking.uri)
    experiment = client.get_experiment_by_name(params.tracking.experiment)
    if experiment is None:
        raise typer.BadParameter(f"no MLflow experiment {params.tracking.experiment!r} yet: run the pipeline")
    runs = client.search_runs([experiment.experiment_id], "tags.stage = 'pipeline'", max_results=1,
                              order_by=["attributes.start_time DESC"])
    if not runs:
        raise typer.BadParameter("no pipeline run recorded yet")
    parent = runs[0]
    children = client.search_runs([experiment.experiment_id], f"tags.mlflow.parentRunId = '{parent.info.run_id}'",
                                  max_results=5000)
    seconds, counts = defaultdict(float), defaultdict(int)
    for run in children:
        if run.info.end_time:
            seconds[run.data.tags["stage"]] += (run.info.end_time - run.info.start_time) / 1000
            counts[run.data.tags["stage"]] += 1
    total = ((parent.info.end_time or max(r.info.end_time or 0 for r in children)) - parent.info.start_time) / 1000
    typer.echo(f"pipeline run {parent.info.run_id}: {total / 60:.1f} min wall")
    typer.echo(f"{'stage':<18}{'runs':>5}{'minutes':>9}{'share':>7}")
    for stage, value in sorted(seconds.items(), key=lambda kv: -kv[1]):
        typer.echo(f"{stage:<18}{counts[stage]:>5}{value / 60:>9.1f}{100 * value / total:>6.0f}%")
    typer.echo(f"{'(outside stages)':<18}{'':>5}{(total - sum(seconds.values())) / 60:>9.1f}"
               f"{100 * (1 - sum(seconds.values()) / total):>6.0f}%  process start-up, DVC hashing")


if __name__ == "__main__":
    app()
