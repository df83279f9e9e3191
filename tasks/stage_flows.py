"""Stage processes as Prefect flow runs: named, tagged, and nested under the pipeline's flow run.

DVC starts every stage in a process of its own, so Prefect cannot see that a stage belongs to the pipeline.
The pipeline's flow exports its flow run id ($GIFT_PREFECT_PARENT_FLOW_RUN); a stage process adds a task
run for itself to that flow run and starts its flow run as the child of that task run: what Prefect does
for a subflow called in-process. The server then mirrors the stage's state onto that task run.
Without a Prefect API (a plain `dvc repro`) a stage runs as a plain function: no server to start.
"""

from __future__ import annotations

import os
import uuid
from contextlib import contextmanager
from typing import Callable

PARENT_FLOW_ENV = "GIFT_PREFECT_PARENT_FLOW_RUN"


def api_configured() -> bool:
    """A Prefect API from the environment, a profile or the clone's prefect.toml (`make serve`)."""
    from prefect.settings import get_current_settings

    return bool(get_current_settings().api.url)


@contextmanager
def exported_flow_run():
    """Inside a flow run: hand its id to the stage processes started meanwhile."""
    from prefect.runtime import flow_run

    previous = os.environ.get(PARENT_FLOW_ENV)
    os.environ[PARENT_FLOW_ENV] = flow_run.id
    try:
        yield flow_run.id
    finally:
        if previous is None:
            os.environ.pop(PARENT_FLOW_ENV, None)
        else:
            os.environ[PARENT_FLOW_ENV] = previous


# `gift run-stage` options -> the names MLflow's params and tags use (tasks/tracking.py AXES)
OPTION_NAMES = {"source": "goal_source", "seed": "goal_seed", "seeds": "eval_seeds"}


def named_options(options: dict) -> dict:
    return {OPTION_NAMES.get(key, key): value for key, value in options.items()}


def stage_tags(stage: str, options: dict) -> list[str]:
    return [f"stage:{stage}", *(f"{key}:{value}" for key, value in named_options(options).items())]


def run_stage_flow(stage: str, options: dict, body: Callable[[], object]):
    """Run `body` as a flow run named after the stage and its options, tagged with them; a child of
    the exported pipeline flow run if there is one."""
    from prefect import Task, flow, get_client, tags
    from prefect.flow_engine import run_flow
    from prefect.states import Pending

    name = " ".join([stage, *map(str, options.values())])
    labels = stage_tags(stage, options)

    def stage_body(options: dict):
        return body()

    stage_flow = flow(name=stage, log_prints=True)(stage_body)
    parent = os.environ.get(PARENT_FLOW_ENV)
    with get_client(sync_client=True) as client:
        tracking_task = None
        if parent:
            tracking_task = client.create_task_run(
                task=Task(name=stage, fn=stage_body), flow_run_id=uuid.UUID(parent), name=name,
                dynamic_key=uuid.uuid4().hex, extra_tags=labels, state=Pending())
        flow_run = client.create_flow_run(stage_flow, name=name, parameters={"options": named_options(options)},
                                          tags=labels,
                                          parent_task_run_id=tracking_task.id if tracking_task else None,
                                          state=Pending())
    with tags(*labels):   # the stage's own flows (rollout and goal shards) carry the same tags
        return run_flow(stage_flow, flow_run=flow_run, parameters={"options": named_options(options)})
