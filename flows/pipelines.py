"""The flows users run: the whole matrix, one ablation family, or the editing-seed robustness table."""

from __future__ import annotations

from prefect import flow

from flows.dvc_tasks import ablation_targets, repro
from gift_core.config import load_params
from tasks.stage_flows import exported_flow_run
from tasks.tracking import pipeline_run


def _run(targets: list[str], profile: str | None, run_name: str) -> list[dict]:
    params = load_params(profile=profile)
    with pipeline_run(params, run_name), exported_flow_run():   # stage flow runs nest under this one
        return repro(targets)   # their stages, several at once (flows/dvc_tasks.py)


@flow(name="gift-pipeline", log_prints=True)
def gift_pipeline(profile: str | None = None) -> list[dict]:
    """Everything in dvc.yaml, ending with the report."""
    return _run(["report"], profile, "gift-pipeline")


@flow(name="gift-ablation", log_prints=True)
def gift_ablation(family: str = "injection", profile: str | None = None) -> list[dict]:
    """One ablation table (injection | modality | goal_quality | seeds), then the report."""
    params = load_params(profile=profile)
    return _run(ablation_targets(params, family) + ["report"], profile, f"gift-ablation-{family}")


@flow(name="gift-seeds", log_prints=True)
def gift_seeds(profile: str | None = None) -> list[dict]:
    """The editing-seed robustness table (goals at every seed, the GIFT policy on each), then the report."""
    params = load_params(profile=profile)
    return _run(ablation_targets(params, "seeds") + ["report"], profile, "gift-seeds")
