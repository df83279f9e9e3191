"""Serve the deployments on a Prefect server: `prefect deployment run 'gift-ablation/injection'`.

`make serve` starts a local server on 127.0.0.1 and then this process (PREFECT_API_URL points at it).
"""

from __future__ import annotations

import argparse
import os

from prefect import serve

from flows.pipelines import gift_ablation, gift_pipeline, gift_seeds
from tasks.prefect_server import start_server, wait_for_server

ABLATIONS = ("injection", "modality", "goal_quality")


def deployments(profile: str | None = None) -> list:
    shared = {"profile": profile}
    return [
        gift_pipeline.to_deployment(name="embedded", parameters=shared),
        *[gift_ablation.to_deployment(name=family.replace("_", "-"), parameters={"family": family, **shared})
          for family in ABLATIONS],
        gift_seeds.to_deployment(name="seeds", parameters=shared),
    ]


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
