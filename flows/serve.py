"""Serve the deployments on a Prefect server: `prefect deployment run 'gift-ablation/injection'`.

`make serve` starts a local server on 127.0.0.1 and then this process (PREFECT_API_URL points at it).
While it serves, the clone's prefect.toml names that server, so `prefect ...` run from the clone's root
in any shell talks to it (Prefect reads ./prefect.toml; a fresh shell has no PREFECT_API_URL).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from contextlib import contextmanager
from pathlib import Path

from prefect import serve

from flows.pipelines import gift_ablation, gift_pipeline, gift_seeds
from gift_core.config import ConfigError, require_applied
from tasks.prefect_server import start_server, wait_for_server

ABLATIONS = ("injection", "modality", "goal_quality", "training_runs")


def deployments(profile: str | None = None) -> list:
    """Their runs are named as `gift pipeline` names its runs (flows/pipelines.py: the flow, the ablation or the
    targets, the profile, the start time) and tagged like the stage runs (deployment:, ablation:, profile:)."""
    shared = {"profile": profile}
    profile_tag = [f"profile:{profile}"] if profile else []
    return [
        gift_pipeline.to_deployment(name="embedded", parameters=shared, tags=["deployment:embedded", *profile_tag]),
        *[gift_ablation.to_deployment(name=family.replace("_", "-"), parameters={"family": family, **shared},
                                      tags=[f"deployment:{family.replace('_', '-')}", f"ablation:{family}",
                                            *profile_tag])
          for family in ABLATIONS],
        gift_seeds.to_deployment(name="seeds", parameters=shared, tags=["deployment:seeds", "ablation:seeds",
                                                                        *profile_tag]),
    ]


@contextmanager
def clone_settings(api_url: str, path: Path = Path("prefect.toml")):
    """Write ./prefect.toml pointing Prefect at `api_url` for as long as the deployments are served."""
    path.write_text(f'# written by `make serve` (flows/serve.py) while it runs\n[api]\nurl = "{api_url}"\n')
    try:
        yield path
    finally:
        path.unlink(missing_ok=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--port", type=int, default=4200)
    parser.add_argument("--profile", default=None)
    parser.add_argument("--no-server", action="store_true", help="use the server at $PREFECT_API_URL")
    args = parser.parse_args()
    try:   # served runs go through DVC, which reads params.yaml
        require_applied(args.profile)
    except ConfigError as error:
        parser.error(str(error))
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))   # so prefect.toml goes
    server = None
    if not args.no_server:
        os.environ["PREFECT_API_URL"] = f"http://127.0.0.1:{args.port}/api"
        server = start_server(args.port)
    try:
        wait_for_server(os.environ["PREFECT_API_URL"])
        print(f"Prefect UI: {os.environ['PREFECT_API_URL'].removesuffix('/api')}  "
              "run e.g.: prefect deployment run 'gift-ablation/injection' --watch", flush=True)
        with clone_settings(os.environ["PREFECT_API_URL"]):
            serve(*deployments(args.profile))
    finally:
        if server:
            server.terminate()


if __name__ == "__main__":
    main()
