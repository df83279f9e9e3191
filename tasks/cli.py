"""The `gift` command: run one stage (what dvc.yaml calls), show the setup, run the whole pipeline."""

from __future__ import annotations

if __name__ == "__main__":   # a stage process: run in the pipeline's zygote if it has one (tasks/zygote.py)
    from tasks.zygote import run_in_zygote

    run_in_zygote()   # exits with the stage's status if the zygote ran it; else on to run it here

import importlib
import json
import os
import re
import signal
import sys
from pathlib import Path
from typing import Optional

import typer

from gift_core.config import ConfigError, load_params, require_applied
from tasks.stage_env import QUIET_WARNINGS, STAGE_ENV
from tasks.stage_flows import api_configured, run_stage_flow

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__)


@app.callback()
def stage_environment() -> None:
    """Fill in STAGE_ENV where the caller has not set it, before any stage imports mujoco or Prefect; the
    quieted warnings also in this process (the environment reaches the processes it starts)."""
    import warnings

    for key, value in STAGE_ENV.items():
        os.environ.setdefault(key, value)
    for message, category in QUIET_WARNINGS:
        warnings.filterwarnings("ignore", message=re.escape(message), category=category)

# stage name -> "module:function". Each function takes (params, **stage options).
STAGES = {
    "make_dataset": "tasks.make_dataset:make_dataset",
    "split": "tasks.split:split",
    "features": "tasks.features:features",
    "editor_pretrain": "tasks.editor:editor_pretrain",
    "editor_lora": "tasks.editor:editor_lora",
    "editor_susie": "tasks.editor:editor_susie",
    "goal_scorer": "tasks.goals:goal_scorer",
    "goals": "tasks.goals:goals",
    "edit_quality": "tasks.edit_quality:edit_quality",
    "pretrain": "tasks.policy:pretrain",
    "finetune": "tasks.policy:finetune",
    "evaluate": "tasks.evaluate:evaluate",
    "goal_info": "tasks.goal_info:goal_info",
    "report": "tasks.report:report_stage",
    "loss_plots": "tasks.loss_plots:loss_plots",
    "videos": "tasks.videos:videos",
}


def _load(params_file: Optional[str], profile: Optional[str], applied: bool = False):
    """Params, or exit 2 with the config error; `applied`: the profile must be in params.yaml (a DVC run)."""
    try:
        params = load_params(params_file, profile)
        if applied:
            require_applied(profile, params_file)
        return params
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
    core, and on a shared machine two threads per process ran the editor tens of times slower. Set through
    OMP_NUM_THREADS, which torch reads when it loads, so stages that never use torch never import it."""
    threads = os.environ.get("GIFT_TORCH_THREADS", "1")
    os.environ["OMP_NUM_THREADS"] = threads
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(int(threads))


def _exit_on_sigterm(stop_group_once_orphaned: bool = False) -> None:
    """SIGTERM (a killed `dvc repro`, a cancelled Prefect run) becomes SystemExit, so the exit handlers run:
    multiprocessing's terminates the rollout workers instead of leaving them orphaned, MLflow ends the run.
    `stop_group_once_orphaned` (a stage): a SIGTERM that comes once the parent is gone (dvc killed: the kernel's
    parent-death signal, tasks/lifetime.py) first goes to the rest of the process group too, the stage's own
    subprocesses, which nothing else would stop (in the zygote its client's watcher kills the group instead)."""
    parent = os.getppid()

    def stop(signum, frame):
        if stop_group_once_orphaned and os.getppid() != parent:
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            os.killpg(0, signal.SIGTERM)
        sys.exit(128 + signum)

    signal.signal(signal.SIGTERM, stop)


@app.command("run-stage")
def run_stage(
    name: str = typer.Argument(..., help=f"one of: {', '.join(STAGES)}"),
    backbone: Optional[str] = typer.Option(None),
    variant: Optional[str] = typer.Option(None),
    benchmark: Optional[str] = typer.Option(None),
    setting: Optional[str] = typer.Option(None),
    source: Optional[str] = typer.Option(None),
    seed: Optional[int] = typer.Option(None),
    seeds: Optional[str] = typer.Option(None, help="evaluate, goals: `evaluation` (default) or `validation` seeds; "
                                        "goal_info: `held_out` (default) or `validation`"),
    training_seed: Optional[int] = typer.Option(None, help="finetune, evaluate, goal_info: a run of "
                                                "extra_training_seeds"),
    params_file: Optional[str] = typer.Option(None, "--params", help="params.yaml to load (default: ./params.yaml)"),
    profile: Optional[str] = typer.Option(None, help="overlay profiles/<name>.yaml (default: $GIFT_PROFILE)"),
):
    """Run one pipeline stage (dvc.yaml's commands call this)."""
    function = stage_function(name)
    params = _load(params_file, profile)
    _limit_threads()
    _exit_on_sigterm(stop_group_once_orphaned=True)
    options = {k: v for k, v in dict(backbone=backbone, variant=variant, benchmark=benchmark, setting=setting,
                                     source=source, seed=seed, seeds=seeds,
                                     training_seed=training_seed).items() if v is not None}
    try:
        if api_configured():   # a flow run named and tagged by the stage, under the pipeline's flow run
            result = run_stage_flow(name, options, lambda: function(params, **options))
        else:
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
    typer.echo(f"python {sys.version.split()[0]}  torch {torch.__version__}  mujoco {mujoco.__version__}")
    from gift_core.hardware import describe

    typer.echo(f"training: {describe()}; pretrain.precision={params.pretrain.precision}, "
               f"finetune.precision={params.finetune.precision}")
    typer.echo("stage environment: " + "  ".join(f"{key}={os.environ[key]}" for key in STAGE_ENV))
    from flows.dvc_tasks import default_jobs

    typer.echo(f"gift pipeline: {default_jobs()} stages at once ($GIFT_PIPELINE_JOBS), "
               f"{os.environ.get('GIFT_TORCH_THREADS', '1')} torch thread(s) per stage process ($GIFT_TORCH_THREADS)")
    typer.echo(f"backbones: {', '.join(params.backbones)}")
    for name, bench in params.benchmarks.items():
        typer.echo(f"benchmark {name}: {len(bench.task_families)} task families x {bench.demos.episodes_per_task} demos, "
                   f"evaluated in {', '.join(params.settings_of(name))}")
    typer.echo(f"evaluated on: {', '.join(params.evaluate.benchmarks)}")
    from tasks.tracking import artifact_root, sqlite_path

    store, root = sqlite_path(params.tracking.uri), artifact_root(params.tracking.uri)
    typer.echo(f"tracking: {params.tracking.uri} (experiment {params.tracking.experiment!r}"
               + (f", store {store.resolve()}, artifacts {root} -> {Path(root).resolve()})" if store else ")"))
    typer.echo(f"stages: {', '.join(STAGES)}")


@app.command("gift-convert")
def gift_convert(base: str = typer.Argument(..., help="a lerobot base checkpoint: hub id or folder (smolvla, pi0, pi05)"),
                 out: str = typer.Argument(..., help="folder to write the GIFT checkpoint into"),
                 lora_rank: int = typer.Option(0, help="> 0: peft LoRA of this rank"),
                 lora_home: str = typer.Option("vlm", help="where LoRA goes: vlm (its language model) or "
                                                           "action_expert (in place of the expert's own weights)"),
                 goal_camera: Optional[str] = typer.Option(None, help="image feature that gets the goal "
                                                                      "(default: the first camera)")):
    """A GIFT checkpoint (gift_<type>) from a base lerobot one: Proj_g copies the base's projector, ZeroConv
    starts at zero, so it acts exactly like the base until fine-tuned (e.g. with lerobot-train)."""
    from gift_core.policies.lerobot_family import convert_to_gift

    fields = {"lora_rank": lora_rank, "lora_home": lora_home, **({"goal_camera": goal_camera} if goal_camera else {})}
    policy = convert_to_gift(base, out, **fields)
    trainable = sum(p.numel() for group in policy.gift_parameter_groups().values() for p in group)
    typer.echo(f"wrote {out} ({policy.config.type}, {trainable} trainable parameters)")


@app.command("use-profile")
def use_profile(name: str, out: str = typer.Option("params.yaml", help="where to write the merged params")):
    """Write params.yaml merged with profiles/NAME.yaml, so `dvc repro` runs that profile."""
    import yaml

    from gift_core.atomic import write_file
    from gift_core.config import deep_merge, profile_path, read_yaml, validate_params

    merged = deep_merge(read_yaml(Path("params.yaml")), read_yaml(profile_path(name, Path.cwd())))
    validate_params(merged, f"params.yaml + profiles/{name}.yaml")
    write_file(out, f"# params.yaml merged with profiles/{name}.yaml by `gift use-profile`\n"
               + yaml.safe_dump(merged, sort_keys=False))
    typer.echo(f"wrote {out} (profile {name})")


@app.command()
def pipeline(
    targets: list[str] = typer.Argument(None, help="dvc targets (default: everything)"),
    profile: Optional[str] = typer.Option(None),
    force: bool = typer.Option(False, help="rerun every stage (dvc repro --force)"),
    jobs: Optional[int] = typer.Option(None, help="stages at once (default: $GIFT_PIPELINE_JOBS, else one per core)"),
):
    """The DVC stages of `targets` (default: all), up to `jobs` at once: the flow gift-pipeline
    (flows/pipelines.py) on one local Prefect server, inside one MLflow parent run (every stage run nests under
    it). SIGTERM / Ctrl-C stop every running stage; the parent run then ends KILLED."""
    from tasks.prefect_server import local_server

    _load(None, profile, applied=True)   # a bad params.yaml, or a profile not in it, fails here with its message
    _exit_on_sigterm()   # the scheduler forwards SIGTERM to the stages while they run; before and after, exit cleanly
    with local_server():
        # Prefect reads its settings when first imported: after local_server has named the server
        from flows.dvc_tasks import StageFailed
        from flows.pipelines import gift_pipeline

        try:
            gift_pipeline(profile=profile, targets=targets or None, jobs=jobs, force=force)
        except StageFailed as failure:   # the flow run is Failed; the stage logs hold the details
            typer.secho(str(failure).splitlines()[0], fg="red", err=True)
            raise typer.Exit(1)


def stage_children(client, experiment_id: str, run_id: str) -> list:
    return client.search_runs([experiment_id], f"tags.mlflow.parentRunId = '{run_id}'", max_results=5000)


@app.command()
def timing(params_file: Optional[str] = typer.Option(None, "--params"),
           run: Optional[str] = typer.Option(None, "--run", help="the pipeline run's MLflow id (default: the newest "
                                             "pipeline run with stage runs under it)")):
    """Where a pipeline run's time went: wall seconds per stage, from its MLflow run tree."""
    from collections import defaultdict

    from mlflow.tracking import MlflowClient

    params = _load(params_file, None)
    client = MlflowClient(tracking_uri=params.tracking.uri)
    experiment = client.get_experiment_by_name(params.tracking.experiment)
    if experiment is None:
        raise typer.BadParameter(f"no MLflow experiment {params.tracking.experiment!r} yet: run the pipeline")
    if run:
        parent = client.get_run(run)
        children = stage_children(client, experiment.experiment_id, run)
    else:   # a fully cached pipeline (or deployment) run has no stage runs: skip those
        candidates = client.search_runs([experiment.experiment_id], "tags.stage = 'pipeline'", max_results=200,
                                        order_by=["attributes.start_time DESC"])
        found = ((r, stage_children(client, experiment.experiment_id, r.info.run_id)) for r in candidates)
        parent, children = next(((r, c) for r, c in found if c), (None, []))
        if parent is None:
            raise typer.BadParameter("no pipeline run with stage runs recorded yet")
    seconds, counts, spans = defaultdict(float), defaultdict(int), []
    for child in children:
        if child.info.end_time:
            seconds[child.data.tags["stage"]] += (child.info.end_time - child.info.start_time) / 1000
            counts[child.data.tags["stage"]] += 1
            spans.append((child.info.start_time / 1000, child.info.end_time / 1000))
    end = parent.info.end_time or max([r.info.end_time or 0 for r in children], default=parent.info.start_time)
    total = max((end - parent.info.start_time) / 1000, 1e-9)
    busy, stage_seconds = covered_seconds(spans), sum(seconds.values())
    typer.echo(f"pipeline run {parent.info.run_id} ({parent.info.run_name}): {total / 60:.1f} min wall; "
               f"{stage_seconds / 60:.1f} stage-minutes, {stage_seconds / max(busy, 1e-9):.2f} stages at once "
               f"on average while any ran")
    typer.echo(f"{'stage':<18}{'runs':>5}{'minutes':>9}{'share':>7}")
    for stage, value in sorted(seconds.items(), key=lambda kv: -kv[1]):
        typer.echo(f"{stage:<18}{counts[stage]:>5}{value / 60:>9.1f}{100 * value / max(stage_seconds, 1e-9):>6.0f}%")
    typer.echo(f"{'(no stage running)':<18}{'':>5}{(total - busy) / 60:>9.1f}{'':>7}  of the wall time: start-up, "
               f"DVC, the scheduler")


@app.command()
def plan(targets: list[str] = typer.Argument(None, help="dvc targets (default: everything)"),
         cores: list[int] = typer.Option(None, "--cores", help="cores, i.e. stages at once (repeatable; "
                                         "default: this machine's `gift pipeline --jobs`)")):
    """Predict how long `targets` take on N cores: the pipeline's scheduler replayed over the DVC DAG with
    every stage's last measured wall time (logs/stages/STAGE.json), and the critical path (flows/plan.py)."""
    from flows.dvc_tasks import default_jobs, stage_graph
    from flows.plan import measured_overhead, measured_seconds, report

    needs = stage_graph(targets or None)
    seconds, missing = measured_seconds(needs)
    typer.echo(report(needs, seconds, missing, cores or [default_jobs()], measured_overhead()))


def covered_seconds(spans: list[tuple[float, float]]) -> float:
    """Length of the union of (start, end) intervals: the wall time during which any stage ran."""
    covered, reach = 0.0, float("-inf")
    for start, end in sorted(spans):
        if end > reach:
            covered += end - max(start, reach)
            reach = end
    return covered


def runs_view_url(base: str, experiment_id: str) -> str:
    """MLflow 3 opens an experiment in its GenAI view; this is the classic runs table, in gift's saved view
    (tasks.tracking.save_runs_views)."""
    from tasks.tracking import RUNS_VIEW_KEY

    return (f"{base}/#/experiments/{experiment_id}/runs?workflowType=machine_learning"
            f"&viewStateShareKey={RUNS_VIEW_KEY}")


@app.command()
def ui(port: int = typer.Option(5000), host: str = typer.Option("127.0.0.1"),
       params_file: Optional[str] = typer.Option(None, "--params")):
    """The MLflow UI for browsing (one worker, no job execution), and the link to the runs view."""
    from tasks.tracking import configure, save_runs_views

    params = _load(params_file, None)
    experiment_id = configure(params)
    save_runs_views(experiment_id)
    typer.echo(f"MLflow runs view: {runs_view_url(f'http://{host}:{port}', experiment_id)}")
    os.environ["MLFLOW_SERVER_ENABLE_JOB_EXECUTION"] = "false"
    os.execvp("mlflow", ["mlflow", "ui", "--backend-store-uri", params.tracking.uri, "--host", host,
                         "--port", str(port), "--workers", "1"])


def declared_plots(dvc_yaml: Path = Path("dvc.yaml")) -> dict[str, str]:
    """Every plot path dvc.yaml's stages declare -> the stage that writes it."""
    import yaml

    declared = {}
    for stage, spec in yaml.safe_load(dvc_yaml.read_text())["stages"].items():
        for entry in spec.get("plots", []):
            declared[entry if isinstance(entry, str) else next(iter(entry))] = stage
    return declared


@app.command()
def plots():
    """`dvc plots show` of the figures that exist (HTML under dvc_plots/), naming the stage that writes
    each one not there yet."""
    import subprocess

    present = []
    for path, stage in declared_plots().items():
        if Path(path).is_file() or Path(path).is_dir() and any(Path(path).iterdir()):
            present.append(path)
        else:
            typer.secho(f"{path}: no figures yet; stage {stage} writes them (gift pipeline {stage})",
                        fg="yellow", err=True)
    if not present:
        raise typer.Exit(1)
    raise typer.Exit(subprocess.run(["dvc", "plots", "show", *present]).returncode)


if __name__ == "__main__":
    app()
