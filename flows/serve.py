"""Serve the deployments on a Prefect server: `prefect deployment run 'gift-ablation/injection'`.

`make serve` starts a local server on 127.0.0.1 and then this process (PREFECT_API_URL points at it).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
import urllib.request

from prefect import serve

from flows.pipelines import gift_ablation, gift_pipeline, gift_seeds

ABLATIONS = ("injection", "modality", "goal_quality")


def deployments(profile: str | None = None) -> list:
    shared = {"profile": profile}
    return [
        gift_pipeline.to_deployment(name="embedded", parameters=shared),
        *[gift_ablation.to_deployment(name=family.replace("_", "-"), parameters={"family": family, **shared})
          for family in ABLATIONS],
        gift_seeds.to_deployment(name="seeds", parameters=shared),
    ]


def wait_for_server(api_url: str, timeout: float = 120.0) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            with urllib.request.urlopen(f"{api_url}/health", timeout=2) as response:
                if response.status == 200:
                    return
        except OSError:
            time.sleep(1)
    raise TimeoutError(f"Prefect server at {api_url} did not answer within {timeout:.0f} s")


def start_server(port: int) -> subprocess.Popen:
    """A local Prefect server on the loopback interface (the caller stops it)."""
    return subprocess.Popen([sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1",
                             "--port", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--port", type=int, default=4200)
    parser.add_argument("--profile", default=None)
    parser.add_argument("--no-server", action="store_true", help="use the server at $PREFECT_API_URL")
    args = parser.parse_args()
    server = None
    if not args.no_server:
        os.environ["PREFECT_API_URL"] = f"http://127.0.0.1:{args.port}/api"
        server = start_server(args.port)
    try:
        wait_for_server(os.environ["PREFECT_API_URL"])
        print(f"Prefect UI: {os.environ['PREFECT_API_URL'].removesuffix('/api')}  "
              "run e.g.: prefect deployment run 'gift-ablation/injection' --watch", flush=True)
        serve(*deployments(args.profile))
    finally:
        if server:
            server.terminate()


if __name__ == "__main__":
    main()
