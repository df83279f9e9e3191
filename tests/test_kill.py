"""kill -9: `dvc repro` of the smoke pipeline's editor-goal evaluation (dataset, goals, pretrain, GIFT fine-tune,
evaluation: every kind of write) SIGKILLed at each of its kill points (no handler runs) and run again each time ends
with the metrics of an uninterrupted run (the `smoke` fixture) and no partial file anywhere.

It runs in a copy of the finished smoke repo with the outputs of the stages that hold a kill point deleted (and no
run-cache), so those stages run from scratch while the editor chain, which holds none, stays up to date. The stages
are forked from a zygote, as under `gift pipeline`: kill -9 of `dvc repro`'s group kills the zygote's child at once
(its client's connection closes; tests/test_zygote.py), and no stage pays the imports again after each kill."""

from __future__ import annotations

import json
import re
import shutil
import time
from pathlib import Path

import pytest

from flows.dvc_tasks import locked_outs
from smoke_repo import copy_finished_repo, kill_group, run, spawn_group, stage_metrics, zygote

pytestmark = pytest.mark.slow

OUTPUT_DIRS = ("data", "models", "goals", "metrics")
TARGET = "evaluate_editor@mini-cogact-tabletop-ours"   # 11 of the smoke pipeline's 25 stages
LEFTOVER_MARKS = (".partial-", ".tmp-", ".old")
# the stages that hold a kill point, and the two between them: their outputs are deleted, so they run again
RERUN = ("make_dataset@tabletop", "split@tabletop", "pretrain@mini-cogact-tabletop", "goals@ours",
         "finetune@mini-cogact-gift-tabletop", TARGET)


def copy_without_rerun_outputs(smoke_repo: Path, repo: Path) -> None:
    copy_finished_repo(smoke_repo, repo)
    shutil.rmtree(repo / ".dvc" / "cache" / "runs")   # no restore from the run-cache: the stages must run
    for stage in RERUN:
        for out in locked_outs(stage, repo / "dvc.lock"):
            path = repo / out["path"]
            shutil.rmtree(path) if path.is_dir() else path.unlink()


def leftovers(repo: Path) -> list[str]:
    """Half-written files and folders (gift_core.atomic's temp names, and resumable checkpoints) under the outputs."""
    found = []
    for top in OUTPUT_DIRS:
        for path in (repo / top).rglob("*") if (repo / top).exists() else []:
            if any(mark in path.name for mark in LEFTOVER_MARKS) or path.name.startswith("checkpoint-"):
                found.append(str(path.relative_to(repo)))
    return sorted(found)


def sidecars(repo: Path, cache: str) -> int:
    return len(list((repo / "goals" / "cache" / cache).glob("*/*.json")))


def running(log: Path, stage: str) -> bool:
    return log.exists() and f"Running stage '{stage}" in log.read_text()


TRAIN_PROGRESS = re.compile(r"train [^:\r\n]+:\s+\d+%\|[^|]*\|\s*(\d+)/(\d+)")


def mid_training(log: Path) -> bool:
    """The training bar has passed its first step and not its last. (A fixed delay after the pretrain stage
    started, 2 s, outlasted the smoke pretrain's 1.2 s on an AVX512-BF16 CPU: the kill then landed in DVC's
    dvc.lock update, which DVC writes in place, and the next repro failed on the truncated lock file.)"""
    steps = TRAIN_PROGRESS.findall(log.read_text()) if log.exists() else []
    return bool(steps) and 0 < int(steps[-1][0]) < int(steps[-1][1])


# (name, condition on (repo, log, goal sidecars before this run) that says we are inside, then a delay)
KILL_POINTS = [
    ("inside a dataset write", lambda repo, log, _: any((repo / "data" / "datasets").glob("*.partial-*")), 1.0),
    ("inside a training step", lambda repo, log, _: running(log, "pretrain@") and mid_training(log), 0.0),
    ("inside a goal write", lambda repo, log, before: sidecars(repo, "ours-42") > before, 0.0),
    ("inside an evaluation", lambda repo, log, _: running(log, "evaluate"), 4.0),
]


def test_sigkill_at_several_points_then_repro_matches_an_uninterrupted_run(smoke, tmp_path):
    """Each `dvc repro` is killed at the first kill point not yet tried that it reaches (whatever DVC's stage
    order), until every point was tried or a repro ran to the end."""
    repo = tmp_path / "repo"
    copy_without_rerun_outputs(smoke["repo"], repo)
    env = {**smoke["server_env"], "PYTHONPATH": str(repo), "PREFECT_HOME": str(repo / ".prefect"),
           "PYTHONUNBUFFERED": "1"}   # log lines at once
    with zygote(repo, env) as (env, forked):
        started, report, remaining = time.perf_counter(), [], list(KILL_POINTS)
        while remaining:
            log = tmp_path / f"repro-{len(report)}.log"
            before = sidecars(repo, "ours-42")
            process = spawn_group(["dvc", "repro", TARGET], repo, env, log)
            deadline, reached = time.time() + 900, None
            while process.poll() is None and reached is None and time.time() < deadline:
                reached = next((point for point in remaining if point[1](repo, log, before)), None)
                time.sleep(0.05)
            if reached is None:   # this repro ran to its end (or hung: then it is stopped and the final repro says why)
                kill_group(process)
                break
            name, _, delay = reached
            time.sleep(delay)
            kill_group(process)
            remaining.remove(reached)
            report.append({"point": name, "left": leftovers(repo)})
        final = run(["dvc", "repro", TARGET], repo, env, timeout=1200)
        lines = [line for log in sorted(tmp_path.glob("repro-*.log")) for line in log.read_text().splitlines()]
        ran = {line.split("'")[1] for line in lines + final.stdout.splitlines() if line.startswith("Running stage")}
        seconds = time.perf_counter() - started
        summary = {"seconds": round(seconds, 1), "kills": report, "not_reached": [p[0] for p in remaining],
                   "ran": sorted(ran)}
        print(json.dumps(summary, indent=1))
        (tmp_path / "kill-report.json").write_text(json.dumps(summary, indent=1))
    assert forked[0] >= len(RERUN), forked   # the stages ran in the zygote's children
    assert not remaining, f"kill points never reached: {summary['not_reached']} (killed at: {report})"
    assert set(RERUN) <= ran, summary
    assert "Running stage" not in run(["dvc", "repro", TARGET], repo, env).stdout, final.stdout   # all done
    assert leftovers(repo) == [], leftovers(repo)
    metrics = stage_metrics(repo)
    assert "metrics/evaluate/mini-cogact-gift-tabletop-ours-42.json" in metrics, sorted(metrics)
    assert metrics == {name: smoke["metrics"][name] for name in metrics}
