"""DVC as its users expect: headline metrics that compare across experiments, loss curves as image plots."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

from gift_core.config import load_params
from gift_core.loss_plots import overlay

ROOT = Path(__file__).resolve().parent.parent

# evaluate-stage metrics files whose success grows with trials_per_task, then the report's summary code
FAKE_EVALUATE = """
import json
from pathlib import Path
from gift_core.config import load_params
from tasks.evaluate import evaluation_name
from gift_core.report import load_evaluations
from tasks.report import write_summary

params = load_params()
trials, source, seed = params.evaluate.trials_per_task, params.evaluate.goal_source, params.goals.seed
for benchmark in params.evaluate.benchmarks:
    for backbone in params.backbones:
        for rank, policy in enumerate(params.evaluate.policies):
            settings = {s: {"success_mean": (rank + 1) * trials / 100} for s in params.settings_of(benchmark)}
            path = Path("metrics/evaluate") / (evaluation_name(backbone, policy, benchmark, source, seed) + ".json")
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps({"backbone": backbone, "policy": policy, "benchmark": benchmark,
                                        "source": source, "seed": seed, "trials_per_task": trials,
                                        "settings": settings}))
write_summary(params, load_evaluations(Path("metrics/evaluate")).runs)
"""

DVC_YAML = """
stages:
  summary:
    cmd: python fake_evaluate.py
    deps: [fake_evaluate.py]
    params: [evaluate.trials_per_task]
    metrics:
      - metrics/summary:
          cache: false
"""


def run(command: list[str], repo: Path) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}",
           "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@localhost", "GIT_COMMITTER_NAME": "t",
           "GIT_COMMITTER_EMAIL": "t@localhost"}
    result = subprocess.run(command, cwd=repo, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, f"{command}: {result.stdout[-2000:]}\n{result.stderr[-3000:]}"
    return result.stdout


@pytest.mark.slow   # three dvc calls that each start Python with the project's imports: about 40 s here
def test_headline_metrics_compare_across_experiments(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    for name in ("params.yaml", ".gitignore"):
        shutil.copy(ROOT / name, repo / name)
    (repo / "fake_evaluate.py").write_text(FAKE_EVALUATE)
    (repo / "dvc.yaml").write_text(DVC_YAML)
    run(["git", "init", "-q"], repo)
    run(["dvc", "init", "-q"], repo)
    run(["dvc", "repro", "-q"], repo)
    params = load_params(repo / "params.yaml")
    trials = params.evaluate.trials_per_task
    summary = repo / "metrics" / "summary" / f"tabletop-{params.backbones[0]}.json"
    assert json.loads(summary.read_text())["gift"]["VM"] == 2 * trials / 100
    run(["git", "add", "-A"], repo)
    tracked = run(["git", "ls-files", "metrics"], repo).split()
    assert tracked and all(name.startswith("metrics/summary/") for name in tracked), tracked

    shown = run(["dvc", "metrics", "show"], repo).strip().splitlines()
    rows = len(params.evaluate.benchmarks) * len(params.backbones)
    assert len(shown) == 1 + rows and max(map(len, shown)) < 160, shown
    run(["git", "commit", "-qm", "baseline"], repo)

    run(["dvc", "exp", "run", "-q", "-S", f"evaluate.trials_per_task={trials + 10}"], repo)
    diff = json.loads(run(["dvc", "metrics", "diff", "--json"], repo))
    change = diff[f"metrics/summary/tabletop-{params.backbones[0]}.json"]["gift.VM"]
    assert change["old"] == 2 * trials / 100 and change["new"] == 2 * (trials + 10) / 100
    shown = json.dumps(json.loads(run(["dvc", "exp", "show", "--json"], repo)))   # HEAD and the experiment
    assert f'"gift": {{"VA": {2 * trials / 100}, "VM": {2 * trials / 100}}}' in shown, shown[:2000]
    assert f'"gift": {{"VA": {2 * (trials + 10) / 100}, "VM": {2 * (trials + 10) / 100}}}' in shown


def test_loss_curves_overlay_in_one_image(tmp_path):
    curves = {}
    for backbone, scale in (("mini-cogact", 1.0), ("mini-openvla", 2.0)):
        curves[backbone] = tmp_path / f"{backbone}.csv"
        curves[backbone].write_text("step,loss\n" + "".join(f"{i},{scale / (i + 1):.6f}\n" for i in range(50)))
    curves["missing"] = tmp_path / "nope.csv"
    out = overlay(curves, tmp_path / "plots" / "pretrain_tabletop.png", "Pretraining loss on tabletop")
    assert out is not None and Image.open(out).size[0] > 500
    assert overlay({"missing": tmp_path / "nope.csv"}, tmp_path / "none.png", "x") is None
