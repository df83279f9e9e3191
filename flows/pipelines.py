"""The flows users run: the stages of dvc.yaml (all, or some targets and what they need), one ablation family, or
the editing-seed robustness table. `gift pipeline` runs gift_pipeline; `make serve` serves all three.

Each is one Prefect flow run and one MLflow parent run of the same name (the flow, its targets or "all", the
profile, the start time), with the targets, jobs, force and profile as params and tags beside the git commit;
the stages run in a zygote (tasks/zygote.py). When it ends, for whatever reason, the stage flow runs it leaves
unfinished are set Crashed, and its last line says what ran, what was skipped and where the logs are.
"""

from __future__ import annotations

import sys
from datetime import datetime
from typing import Callable

from prefect import flow

from flows.dvc_tasks import StageFailed, ablation_targets, default_jobs, record_pipeline_times, repro, summary
from gift_core.config import load_params, require_applied
from tasks.stage_flows import end_unfinished_children, exported_flow_run, tag_flow_run
from tasks.tracking import git_commit, pipeline_run
from tasks.zygote import zygote_server


def run_name(what: str, profile: str, started: datetime | None = None) -> str:
    """e.g. `pipeline all embedded 12-17 23:05:09`, `pipeline split@tabletop smoke ...`, `ablation injection paper ...`."""
    return f"{what} {profile} {(started or datetime.now()):%m-%d %H:%M:%S}"   # to the second: runs started within a minute differ


def targets_label(targets: list[str] | None) -> str:
    return "all" if not targets else targets[0] if len(targets) == 1 else f"{targets[0]} +{len(targets) - 1}"


def _flow_run_name(what: Callable[[dict], str]) -> Callable[[], str]:
    """A flow_run_name for Prefect, from the flow run's own parameters (a deployment run's too)."""
    def name() -> str:
        from prefect.runtime import flow_run

        parameters = flow_run.parameters
        return run_name(what(parameters), load_params(profile=parameters.get("profile")).profile)
    return name


def run_stages(targets: list[str] | None, profile: str | None, jobs: int | None = None,
               force: bool = False) -> list[dict]:
    """Inside one of the flows below: bring `targets` (None: every stage) up to date (flows/dvc_tasks.py)."""
    from prefect.runtime import flow_run

    require_applied(profile)   # a deployment's profile too: DVC reads params.yaml
    params = load_params(profile=profile)
    settings = {"targets": targets or "all", "jobs": jobs or default_jobs(), "force": force}
    try:
        with pipeline_run(params, flow_run.name, settings), exported_flow_run() as flow_run_id:
            tag_flow_run(flow_run_id, {"profile": params.profile, "git_commit": git_commit(),
                                       **{k: ",".join(v) if isinstance(v, list) else v for k, v in settings.items()}})
            try:   # the zygote (started only if a stage is stale) sees the environment the stages get
                results = repro(targets, jobs, force, while_running=zygote_server)
            finally:
                end_unfinished_children(flow_run_id, "the pipeline ended before this stage did")
    except StageFailed as failure:
        _tell(summary(failure.results, failure.failed, failure.not_run))
        raise
    record_pipeline_times(results, targets, settings["jobs"], _pipeline_started())
    _tell(summary(results))
    return results


def _pipeline_started() -> float:
    """When this pipeline started, wall clock: its process (`gift pipeline`: imports and Prefect's start-up count),
    or its flow run when a served process runs it as a deployment."""
    import psutil
    from prefect.context import FlowRunContext

    context = FlowRunContext.get()
    run = context.flow_run if context else None
    if run is not None and run.deployment_id is not None and run.start_time is not None:
        return run.start_time.timestamp()
    return psutil.Process().create_time()


def _tell(line: str) -> None:
    """To the terminal (a flow's print goes to its Prefect log only) and to the Prefect log."""
    from prefect import get_run_logger

    sys.stdout.write(line + "\n")
    sys.stdout.flush()
    get_run_logger().info(line)


@flow(name="gift-pipeline", flow_run_name=_flow_run_name(lambda p: f"pipeline {targets_label(p.get('targets'))}"),
      log_prints=True)
def gift_pipeline(profile: str | None = None, targets: list[str] | None = None, jobs: int | None = None,
                  force: bool = False) -> list[dict]:
    """The stages of `targets` and what they need; with none, every stage in dvc.yaml (the report, the loss
    plots and the videos included)."""
    return run_stages(targets or None, profile, jobs, force)


@flow(name="gift-ablation", flow_run_name=_flow_run_name(lambda p: f"ablation {p['family']}"), log_prints=True)
def gift_ablation(family: str = "injection", profile: str | None = None) -> list[dict]:
    """One ablation table (injection | modality | goal_quality | seeds | training_runs), then the report."""
    return run_stages(ablation_targets(load_params(profile=profile), family) + ["report"], profile)


@flow(name="gift-seeds", flow_run_name=_flow_run_name(lambda p: "seeds"), log_prints=True)
def gift_seeds(profile: str | None = None) -> list[dict]:
    """The editing-seed robustness table (goals at every seed, the GIFT policy on each), then the report."""
    return run_stages(ablation_targets(load_params(profile=profile), "seeds") + ["report"], profile)
