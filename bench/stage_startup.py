# bench: diagnostic: needs a pipeline repo (--repo), so `make bench` skips it; run it by hand
"""Stage start-up: a few cheap real stages run as `python -m tasks.cli run-stage ...`, each in a process of
its own (today's `dvc repro`) vs through the zygote (tasks/zygote.py, as `gift pipeline` runs them).

Needs a repository where the smoke pipeline ran (the `smoke` test fixture leaves one under
/tmp/pytest-of-*/pytest-*/smoke0/repo); its outputs and params are copied, with this checkout's code, to a
temporary folder, so nothing of it changes. No Prefect API is set (the stages run as plain functions) in
both paths. Wall and CPU seconds per stage (the zygote path's CPU: the client's plus its forked child's,
with the rollout workers it reaped), median over the rounds, in-process and zygote interleaved; and the
zygote's own one-off preload. Asserts nothing.

    python bench/stage_startup.py --repo SMOKE_REPO [--rounds 3]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]
from smoke_repo import copy_checkout  # noqa: E402
from tasks.zygote import start_zygote  # noqa: E402

STAGES = [["split", "--benchmark", "tabletop"], ["loss_plots"],
          ["goal_info", "--backbone", "mini-cogact", "--benchmark", "tabletop"]]
OUTPUTS = ("params.yaml", "data", "models", "goals", "metrics", "mlflow", "reports")


def zygote_cpu(pid: int) -> float:
    """CPU seconds of the zygote itself and of the children it reaped (/proc/PID/stat: utime stime cutime cstime)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return sum(map(int, fields[11:15])) / os.sysconf("SC_CLK_TCK")


def timed(command: list[str], repo: Path, env: dict, zygote_pid: int | None = None) -> tuple[float, float]:
    before, zygote_before = resource.getrusage(resource.RUSAGE_CHILDREN), zygote_cpu(zygote_pid) if zygote_pid else 0.0
    started = time.perf_counter()
    result = subprocess.run(command, cwd=repo, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - started
    if result.returncode:
        raise SystemExit(f"{' '.join(command)} exited {result.returncode}:\n{result.stderr[-3000:]}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return wall, cpu + (zygote_cpu(zygote_pid) - zygote_before if zygote_pid else 0.0)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repo", type=Path, required=True, help="a repository where the smoke pipeline ran")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="gift-startup-"))
    repo = work / "repo"
    repo.mkdir()
    copy_checkout(repo)
    for name in OUTPUTS:
        source = args.repo / name
        if source.is_dir():
            shutil.copytree(source, repo / name, dirs_exist_ok=True)
        elif source.exists():
            shutil.copy2(source, repo / name)
    env = {**os.environ, "PYTHONPATH": str(repo), "PREFECT_HOME": str(repo / ".prefect")}
    env.pop("PREFECT_API_URL", None)
    env.pop("GIFT_ZYGOTE", None)
    socket_path = str(work / "zygote.sock")
    zygote = start_zygote(socket_path, cwd=repo, env=env, stderr=subprocess.DEVNULL)
    zygote_env = {**env, "GIFT_ZYGOTE": socket_path}
    cli = [sys.executable, "-m", "tasks.cli"]
    try:
        started = time.perf_counter()
        subprocess.run(cli + ["--help"], cwd=repo, env=zygote_env, capture_output=True)   # waits for the preload
        preload = (time.perf_counter() - started, zygote_cpu(zygote.pid))
        seconds = {(" ".join(stage), path): [] for stage in STAGES for path in ("alone", "zygote")}
        for _ in range(args.rounds):
            for stage in STAGES:
                command = cli + ["run-stage", *stage]
                seconds[" ".join(stage), "alone"].append(timed(command, repo, env))
                seconds[" ".join(stage), "zygote"].append(timed(command, repo, zygote_env, zygote.pid))
    finally:
        zygote.terminate()
        zygote.wait()
        shutil.rmtree(work)
    print(f"zygote preload (once per pipeline): {preload[0]:.1f} s wall, {preload[1]:.1f} s CPU")
    print(f"{'stage':<40}{'alone wall':>11}{'cpu':>7}{'zygote wall':>13}{'cpu':>7}{'wall x':>8}{'cpu x':>7}")
    for stage in STAGES:
        name = " ".join(stage)
        (wall_a, cpu_a), (wall_z, cpu_z) = ([statistics.median(v) for v in zip(*seconds[name, path])]
                                            for path in ("alone", "zygote"))
        print(f"{name:<40}{wall_a:>11.2f}{cpu_a:>7.2f}{wall_z:>13.2f}{cpu_z:>7.2f}"
              f"{wall_a / wall_z:>8.1f}{cpu_a / cpu_z:>7.1f}")
    print(f"load average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
