"""A reference result to diff against: the report's headline summaries committed; a fresh clone's run compares
with them through `dvc metrics diff`, and `gift plots` says which figures do not exist yet."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from PIL import Image
from typer.testing import CliRunner

from gift_core.config import load_params
from gift_core.hardware import capability
from tasks.cli import app
from tasks.report import write_provenance
from tasks.tracking import cpu_model
from test_dvc import FAKE_EVALUATE

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}", "GIT_AUTHOR_NAME": "t",
       "GIT_AUTHOR_EMAIL": "t@localhost", "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@localhost"}


def run(command: list[str], cwd: Path) -> str:
    result = subprocess.run(command, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0 and "failed" not in result.stderr, \
        f"{command}: {result.stdout[-2000:]}\n{result.stderr[-3000:]}"
    return result.stdout


def report_summaries(repo: Path, monkeypatch) -> None:
    """The report stage's summary and provenance writers, over evaluate metrics whose success follows
    evaluate.trials_per_task (tests/test_dvc.py)."""
    monkeypatch.chdir(repo)
    exec(compile(FAKE_EVALUATE, "fake_evaluate.py", "exec"), {})
    write_provenance(load_params())


@pytest.mark.slow   # five dvc and git calls: about 20 s here
def test_a_fresh_clone_diffs_its_run_against_the_committed_reference(tmp_path, monkeypatch):
    origin, clone = tmp_path / "origin", tmp_path / "clone"
    origin.mkdir()
    for name in ("dvc.yaml", "params.yaml", ".gitignore"):
        shutil.copy(ROOT / name, origin / name)
    run(["git", "init", "-q"], origin)
    run(["dvc", "init", "-q"], origin)
    run(["git", "add", "-A"], origin)
    run(["git", "commit", "-qm", "code"], origin)
    code_commit = run(["git", "rev-parse", "HEAD"], origin).strip()
    report_summaries(origin, monkeypatch)   # the reference run
    run(["git", "add", "metrics/summary"], origin)
    run(["git", "commit", "-qm", "reference"], origin)
    assert run(["git", "status", "--porcelain"], origin) == ""   # nothing else of the run is tracked

    run(["git", "clone", "-q", str(origin), str(clone)], tmp_path)
    params = load_params(clone / "params.yaml")
    summary = f"metrics/summary/tabletop-{params.backbones[0]}.json"
    shown = json.loads(run(["dvc", "metrics", "show", "--json"], clone))
    reference = shown[""]["data"]
    trials = params.evaluate.trials_per_task
    assert reference[summary]["data"]["gift"]["VM"] == 2 * trials / 100
    assert reference["metrics/summary/provenance.json"]["data"] == {
        "git_commit": code_commit[:12], "cpu": cpu_model(), "cpu_capability": capability().cpu,
        "cores": os.cpu_count(), "profile": params.profile,
        "training_precision": {"pretrain": "none", "finetune": "none"}}   # no training stage ran here

    # the newcomer's figures: none before the report, then dvc plots show into the git-ignored dvc_plots/
    monkeypatch.chdir(clone)
    before = CliRunner().invoke(app, ["plots"])
    assert before.exit_code == 1 and "reports/figures: no figures yet; stage report writes them" in before.output
    (clone / "reports" / "plots").mkdir(parents=True)
    Image.new("RGB", (64, 48), "white").save(clone / "reports" / "plots" / "pretrain_tabletop.png")
    after = CliRunner().invoke(app, ["plots"])
    assert after.exit_code == 0 and "reports/plots" not in after.output, after.output
    assert (clone / "dvc_plots" / "index.html").exists()
    assert "dvc_plots" not in run(["git", "status", "--porcelain", "--ignored=no"], clone)

    # the newcomer's run, with one param changed (the tree is then dirty), against the reference
    changed = yaml.safe_load((clone / "params.yaml").read_text())
    changed["evaluate"]["trials_per_task"] = trials + 10
    (clone / "params.yaml").write_text(yaml.safe_dump(changed, sort_keys=False))
    report_summaries(clone, monkeypatch)
    diff = json.loads(run(["dvc", "metrics", "diff", "--json"], clone))
    assert diff[summary]["gift.VM"]["old"] == 2 * trials / 100
    assert diff[summary]["gift.VM"]["new"] == 2 * (trials + 10) / 100
    reference_commit = run(["git", "rev-parse", "HEAD"], clone).strip()
    assert diff["metrics/summary/provenance.json"]["git_commit"] == {"old": code_commit[:12],
                                                                     "new": reference_commit[:12] + "+dirty"}


def test_provenance_names_the_cpu_capability_and_the_training_precisions(tmp_path, monkeypatch):
    """Two AMD EPYCs, one AVX2-only and one with AVX512-BF16, train in float32 and bfloat16 (`precision: auto`),
    so their bases and every number differ: the reference says which it was."""
    shutil.copy(ROOT / "params.yaml", tmp_path / "params.yaml")
    monkeypatch.chdir(tmp_path)
    for stage, name, precision in [("pretrain", "tabletop-mini-cogact", "bfloat16"),
                                   ("pretrain", "metaworld-mini-cogact", "bfloat16"),
                                   ("finetune", "tabletop-mini-cogact-gift", "float32")]:
        (tmp_path / "metrics" / stage).mkdir(parents=True, exist_ok=True)
        (tmp_path / "metrics" / stage / f"{name}.json").write_text(json.dumps({"precision": precision, "steps": 3}))
    (tmp_path / "metrics" / "finetune" / "tabletop-mini-cogact-gift-loss.csv").write_text("step,loss\n0,1\n")
    written = json.loads(write_provenance(load_params()).read_text())
    assert written["cpu_capability"] == capability().cpu
    assert written["training_precision"] == {"pretrain": "bfloat16", "finetune": "float32"}
