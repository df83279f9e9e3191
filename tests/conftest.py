import os
import signal
import sys
import time
from contextlib import contextmanager

import pytest

from tasks.stage_env import STAGE_ENV  # noqa: E402  (standard library only)

os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["TRANSFORMERS_OFFLINE"] = "1"
for key in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "PREFECT_SERVER_ANALYTICS_ENABLED",
            "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "MLFLOW_ALLOW_FILE_STORE"):   # the stages' values
    os.environ.setdefault(key, STAGE_ENV[key])
if os.environ.get("PYTEST_XDIST_WORKER") and os.environ.get("PREFECT_HOME"):   # a Prefect database per worker
    os.environ["PREFECT_HOME"] = os.path.join(os.environ["PREFECT_HOME"], os.environ["PYTEST_XDIST_WORKER"])
    os.makedirs(os.environ["PREFECT_HOME"], exist_ok=True)


def pytest_configure(config):
    """SIGTERM (`timeout`, CI's time limit) ends the run as Ctrl-C does: the fixtures' teardown stops their Prefect
    servers, and subprocess.run kills the command it waits on (a `gift pipeline`, whose processes die with it)."""
    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, interrupt)


def pytest_collection_modifyitems(items):
    """Under pytest-xdist (`make test` runs one worker per core, --dist loadgroup) every test of the `smoke` fixture
    runs on one worker, so the smoke pipeline runs once. They come first: their worker starts the smoke pipeline
    (~12 min of tests in one chain) at once, and takes other tests once it is done."""
    smoke = [item for item in items if "smoke" in getattr(item, "fixturenames", ())]
    for item in smoke:
        item.add_marker(pytest.mark.xdist_group("smoke"))
    items[:] = smoke + [item for item in items if item not in smoke]


@contextmanager
def prefect_server(home: str, log: str):
    """A Prefect server with its database under `home` (not the caller's .prefect), logging to `log`, for the
    duration; yields its API URL."""
    from tasks.prefect_server import free_port, start_server, wait_for_server

    port = free_port()
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("PREFECT_HOME", home)
        server = start_server(port, log)
    url = f"http://127.0.0.1:{port}/api"
    try:
        wait_for_server(url, process=server)
        yield url
    finally:
        server.terminate()
        server.wait(timeout=30)


@pytest.fixture(scope="session")
def prefect_api(tmp_path_factory):
    """One Prefect server per test process (a database of its own), for every module that needs one: a server
    start costs ~20 s of CPU. Yields its API URL; the smoke pipeline's server is its own (`smoke`)."""
    from tasks.prefect_server import drain_workers

    home = tmp_path_factory.mktemp("prefect")
    with prefect_server(str(home), str(home / "server.log")) as url:
        yield url
        drain_workers()   # the logs and events still queued for it, before it stops


@pytest.fixture(scope="session")
def smoke(tmp_path_factory):
    """The smoke pipeline run once per session (`python -m tasks.cli pipeline` in a fresh smoke repo, with a
    Prefect server); shared by test_pipeline.py and test_kill.py."""
    from smoke_repo import make_smoke_repo, run, stage_metrics

    repo = tmp_path_factory.mktemp("smoke") / "repo"
    env = make_smoke_repo(repo)
    with prefect_server(env["PREFECT_HOME"], str(repo.parent / "prefect-server.log")) as api_url:
        env_with_server = {**env, "PREFECT_API_URL": api_url}
        started = time.perf_counter()
        run([sys.executable, "-m", "tasks.cli", "pipeline"], repo, env_with_server, timeout=1200)
        yield {"repo": repo, "env": env, "server_env": env_with_server, "api_url": api_url,
               "seconds": time.perf_counter() - started, "metrics": stage_metrics(repo)}
