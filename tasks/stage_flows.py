"""Stage processes as Prefect flow runs: named, tagged, and nested under the pipeline's flow run.

DVC starts every stage in a process of its own, so Prefect cannot see that a stage belongs to the pipeline.
The pipeline's flow exports its flow run id ($GIFT_PREFECT_PARENT_FLOW_RUN); a stage process adds a task
run for itself to that flow run and starts its flow run as the child of that task run: what Prefect does
for a subflow called in-process. The server then mirrors the stage's state onto that task run.
Without a Prefect API (a plain `dvc repro`) a stage runs as a plain function: no server to start.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
import urllib.request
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
    watch_server(name)
    with tags(*labels):   # the stage's own flows (rollout and goal shards) carry the same tags
        return run_flow(stage_flow, flow_run=flow_run, parameters={"options": named_options(options)})


SERVER_CHECK_SECONDS, SERVER_MISSES = 5.0, 3


def watch_server(stage: str, every: float = SERVER_CHECK_SECONDS, misses: int = SERVER_MISSES) -> threading.Thread:
    """A stage whose Prefect server stops answering fails within about every * (misses + 1) + 10 seconds,
    naming the server, instead of retrying each call for a minute and hanging in its exit handlers."""
    from prefect.settings import get_current_settings

    api_url = get_current_settings().api.url

    def watch() -> None:
        missed = 0
        while missed < misses:
            time.sleep(every)
            try:
                with urllib.request.urlopen(f"{api_url}/health", timeout=every):
                    missed = 0
            except OSError:
                missed += 1
        print(f"stage {stage}: the Prefect server at {api_url} stopped answering ({misses} health checks "
              f"{every:.0f} s apart); stopping the stage", file=sys.stderr, flush=True)
        deadline = threading.Timer(10.0, _kill_stage)   # its exit handlers get 10 s (they retry the server)
        deadline.daemon = True
        deadline.start()
        os.kill(os.getpid(), signal.SIGTERM)   # tasks.cli: SystemExit, the exit handlers stop the workers

    thread = threading.Thread(target=watch, name="prefect-server-watch", daemon=True)
    thread.start()
    return thread


def _kill_stage() -> None:
    """SIGKILL this stage and its worker processes."""
    import psutil

    for child in psutil.Process().children(recursive=True):
        child.kill()
    os._exit(1)


def tag_flow_run(flow_run_id: str, tags: dict) -> None:
    """Add `key:value` tags to a running flow run (the pipeline's: its profile, targets, jobs and commit)."""
    from prefect import get_client

    with get_client(sync_client=True) as client:
        run = client.read_flow_run(uuid.UUID(str(flow_run_id)))
        client.update_flow_run(run.id, tags=sorted({*run.tags, *(f"{k}:{v}" for k, v in tags.items())}))


def end_unfinished_children(flow_run_id: str, why: str) -> list[str]:
    """Set Crashed every flow run under `flow_run_id` (the stages' and theirs) that is not in a final state: a
    stage process killed, or stopped before it could tell the server, would read RUNNING for ever. Returns
    their names."""
    from prefect import get_client
    from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterParentFlowRunId
    from prefect.states import Crashed

    ended, parents = [], [uuid.UUID(str(flow_run_id))]
    try:
        with get_client(sync_client=True) as client:
            while parents:
                children = client.read_flow_runs(flow_run_filter=FlowRunFilter(
                    parent_flow_run_id=FlowRunFilterParentFlowRunId(any_=parents)))
                for child in children:
                    if child.state is None or not child.state.is_final():
                        client.set_flow_run_state(child.id, Crashed(message=why), force=True)
                        ended.append(child.name)
                parents = [child.id for child in children]
    except Exception as error:   # the server gone too: the pipeline's own error is the one to show
        print(f"could not set the unfinished stage flow runs Crashed: {error}", file=sys.stderr)
    return ended
