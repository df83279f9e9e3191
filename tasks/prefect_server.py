"""A local Prefect server on the loopback interface, shared by every stage process of one pipeline run.

Without one, each stage process that runs a flow boots its own ephemeral API (about 12 s each here);
with one, a flow run costs well under a second.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import urllib.request
from contextlib import contextmanager

from tasks.lifetime import terminated_with_parent


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_for_server(api_url: str, timeout: float = 120.0, process: subprocess.Popen | None = None) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if process is not None and process.poll() is not None:
            raise RuntimeError(f"Prefect server exited with code {process.returncode} before answering")
        try:
            with urllib.request.urlopen(f"{api_url}/health", timeout=2) as response:
                if response.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    raise TimeoutError(f"Prefect server at {api_url} did not answer within {timeout:.0f} s")


def start_server(port: int, log_path: str | None = None) -> subprocess.Popen:
    log = open(log_path, "ab") if log_path else subprocess.DEVNULL
    """`prefect server start` on 127.0.0.1:port; it gets SIGTERM when the calling thread's process dies (even by
    SIGKILL), and takes about 12 s to stop."""
    return subprocess.Popen([sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1",
                             "--port", str(port)], stdout=log, stderr=subprocess.STDOUT, **terminated_with_parent())


def drain_workers(timeout: float = 15.0) -> None:
    """Send what this process's Prefect log and event workers still hold while the server is up. Left for
    interpreter exit, they retry a server that is gone, item by item, for many minutes."""
    from prefect.events.worker import EventsWorker
    from prefect.logging.handlers import APILogWorker

    for worker in (APILogWorker, EventsWorker):
        worker.drain_all(timeout=timeout, at_exit=False)


@contextmanager
def local_server(port: int | None = None):
    """Use $PREFECT_API_URL if set; else start a server for the duration and point the environment at it."""
    if os.environ.get("PREFECT_API_URL"):
        yield os.environ["PREFECT_API_URL"]
        return
    port = port or free_port()
    api_url = f"http://127.0.0.1:{port}/api"
    process = start_server(port)
    try:
        wait_for_server(api_url, process=process)
        os.environ["PREFECT_API_URL"] = api_url
        yield api_url
    finally:
        if "prefect" in sys.modules:
            drain_workers()
        os.environ.pop("PREFECT_API_URL", None)
        process.terminate()
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
