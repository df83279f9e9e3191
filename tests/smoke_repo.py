"""The smoke repository the slow pipeline tests share: a copy of the checkout on the smoke profile, with git."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run(command: list[str], repo: Path, env: dict, timeout: float = 900, check: bool = True):
    result = subprocess.run(command, cwd=repo, env=env, capture_output=True, text=True, timeout=timeout)
    if check and result.returncode:
        raise AssertionError(f"{' '.join(command)} exited {result.returncode}:\n{result.stdout[-4000:]}\n"
                             f"{result.stderr[-6000:]}")
    return result


def copy_checkout(dest: Path) -> None:
    listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True,
                            text=True, check=True).stdout.split()
    for name in listed:
        source = ROOT / name
        if source.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, dest / name)


def copy_finished_repo(repo: Path, dest: Path) -> None:
    """A copy of a finished smoke repo (outputs, DVC cache, git) without its Prefect home, which is the server's."""
    shutil.copytree(repo, dest, symlinks=True, ignore=shutil.ignore_patterns(".prefect"))


@contextmanager
def zygote(repo: Path, env: dict):
    """A zygote serving `repo`'s stage commands as `gift pipeline` starts one (tasks/zygote.py), so each stage
    skips the ~10 CPU-seconds of imports. Yields `env` with $GIFT_ZYGOTE and a list that, once the block has
    ended, holds the number of stage processes the zygote forked (for the caller to check)."""
    from tasks.zygote import ENV_VAR, start_zygote

    folder = tempfile.mkdtemp(prefix="gift-zygote-")   # a Unix socket path is at most 107 bytes
    path, forked = os.path.join(folder, "socket"), []
    process = start_zygote(path, cwd=repo, env=env, start_new_session=True, stderr=subprocess.PIPE, text=True)
    try:
        yield {**env, ENV_VAR: path}, forked
    finally:
        process.terminate()
        report = process.communicate(timeout=30)[1]
        shutil.rmtree(folder, ignore_errors=True)
        match = re.search(r"zygote: (\d+) stage process", report)
        forked.append(int(match[1]) if match else 0)


def register_stage(repo: Path, name: str, body: str) -> None:
    """A stage module tasks/<name>.py in the copy, listed in its tasks/cli.py STAGES (as a real stage is)."""
    (repo / "tasks" / f"{name}.py").write_text(body)
    cli = repo / "tasks" / "cli.py"
    entry = f'    "{name}": "tasks.{name}:{name}",\n'
    if entry not in cli.read_text():
        cli.write_text(cli.read_text().replace('STAGES = {\n', 'STAGES = {\n' + entry))


def make_smoke_repo(repo: Path) -> dict:
    """Copy the checkout to repo, `use-profile smoke`, commit; returns the environment to run it in."""
    repo.mkdir(parents=True)
    copy_checkout(repo)
    env = {**os.environ, "PYTHONPATH": str(repo), "PREFECT_HOME": str(repo / ".prefect"),
           "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "PREFECT_LOGGING_LEVEL": "WARNING",
           "GIT_AUTHOR_NAME": "gift-test", "GIT_AUTHOR_EMAIL": "test@localhost",
           "GIT_COMMITTER_NAME": "gift-test", "GIT_COMMITTER_EMAIL": "test@localhost"}
    env.pop("PREFECT_API_URL", None)
    env.pop("GIFT_PROFILE", None)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env["PATH"]
    run(["git", "init", "-q"], repo, env)
    run([sys.executable, "-m", "tasks.cli", "use-profile", "smoke"], repo, env)
    run(["git", "add", "-A"], repo, env)
    run(["git", "commit", "-qm", "smoke"], repo, env)
    return env


def spawn_group(command: list[str], repo: Path, env: dict, log: Path) -> subprocess.Popen:
    """Start command as the leader of a new process group (its stages and workers join that group)."""
    with open(log, "w") as out:
        return subprocess.Popen(command, cwd=repo, env=env, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)


def kill_group(process: subprocess.Popen) -> None:
    """SIGKILL the whole process group, as a power cut or the OOM killer would: no handler runs."""
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait(timeout=60)


# Measured, not deterministic: left out when two runs' metrics are compared.
TIMING_WORDS = ("second", "latency", "wall", "generated", "hits")


def _drop_timings(value):
    if isinstance(value, dict):
        return {k: _drop_timings(v) for k, v in value.items() if not any(w in k for w in TIMING_WORDS)}
    if isinstance(value, list):
        return [_drop_timings(v) for v in value]
    return value


def stage_metrics(repo: Path) -> dict:
    """Every stage's metrics file, relative path -> its content without the timings."""
    import json

    return {str(p.relative_to(repo)): _drop_timings(json.loads(p.read_text()))
            for p in sorted((repo / "metrics").rglob("*.json"))}
