"""The pipeline's bookkeeping without a server (fast): what DVC's lock says changed, the log a viewer gets, the last
line, the run names, the deployments' tags, the warnings quieted in the stage environment. The scheduler on real
DVC and Prefect: tests/test_prefect.py."""

from __future__ import annotations

import os
import subprocess
import sys
from datetime import datetime
from pathlib import Path

import pytest

from flows.dvc_tasks import locked_outs, readable_log, repro_command, summary
from flows.pipelines import run_name, targets_label
from tasks.tracking import variant_first


def test_locked_outs_reads_one_stages_outputs_and_none_when_unreadable(tmp_path):
    lock = tmp_path / "dvc.lock"
    lock.write_text("schema: '2.0'\nstages:\n  a:\n    cmd: x\n    outs:\n    - path: a.txt\n      md5: 1\n")
    assert locked_outs("a", lock) == [{"path": "a.txt", "md5": 1}]
    assert locked_outs("b", lock) is None
    lock.write_text("schema: '2.0'\nstages:\n  a:\n    outs: [")   # caught half-written by another stage
    assert locked_outs("a", lock) is None
    assert locked_outs("a", tmp_path / "missing.lock") is None


def test_readable_log_keeps_a_line_per_tenth_of_a_progress_bar():
    bar = "".join(f"\rtrain gift: {p:3d}%|{'#' * (p // 10):<10}| {p}/100" for p in range(101))
    lines = readable_log(f"Running stage 'x':\n{bar}\ndone\n").splitlines()
    progress = [line for line in lines if line.startswith("train gift")]
    assert [line.split(":")[1].split("%")[0].strip() for line in progress] == [str(p) for p in range(0, 101, 10)]
    assert lines[0] == "Running stage 'x':" and lines[-1] == "done"


def test_summary_says_what_ran_what_was_skipped_and_where_the_logs_are():
    record = {"seconds": 1.0, "log": "logs/stages/x.log"}
    results = [{**record, "stage": "a", "ran": True, "restored": False, "changed": True},
               {**record, "stage": "b", "ran": False, "restored": True, "changed": True},
               {**record, "stage": "c", "ran": False, "restored": False, "changed": False}]
    assert summary(results) == ("stages: ran 1 (a); restored 1 from DVC's run-cache; 1 up to date. "
                                "Logs: logs/stages/<stage>.log")
    assert "; failed 1 (d); not run 2." in summary(results, ["d"], ["e", "f"])


def test_run_names_tell_runs_apart():
    started = datetime(2026, 12, 17, 23, 5)
    assert run_name(f"pipeline {targets_label(None)}", "embedded", started) == "pipeline all embedded 12-17 23:05:00"
    assert targets_label(["split@tabletop"]) == "split@tabletop"
    assert targets_label(["a", "b", "c"]) == "a +2"
    assert variant_first("evaluate-mini-cogact-gift-tabletop-gt-42", "gift") == "gift: evaluate-mini-cogact-tabletop-gt-42"
    assert variant_first("evaluate-mini-cogact-gift_no_lang-tabletop", "gift") == "evaluate-mini-cogact-gift_no_lang-tabletop"
    assert variant_first("pretrain-mini-cogact-tabletop", None) == "pretrain-mini-cogact-tabletop"


def test_deployment_runs_are_named_and_tagged_like_stage_runs():
    from flows.serve import deployments

    tags = {d.name: set(d.tags) for d in deployments("smoke")}
    assert tags["injection"] == {"deployment:injection", "ablation:injection", "profile:smoke"}
    assert tags["embedded"] == {"deployment:embedded", "profile:smoke"}
    from flows.pipelines import gift_ablation, gift_pipeline

    assert callable(gift_pipeline.flow_run_name) and callable(gift_ablation.flow_run_name)


def test_each_ablation_deployment_runs_stages_of_the_dvc_yaml_on_its_own_benchmark():
    """`prefect deployment run gift-ablation/<family>` reruns DVC stages by name: on the default params, every
    name it gives is a stage of dvc.yaml, the injection and modality stages run on `ablations.benchmark`, the
    seed ones on `goal_quality.benchmark` and the goal-quality ones on both (ablations.goal_sources)."""
    from dvc.repo import Repo

    from flows.dvc_tasks import ablation_targets
    from gift_core.config import load_params

    root = Path(__file__).resolve().parent.parent
    params = load_params(root / "params.yaml")
    with Repo(str(root)) as repo:
        commands = {stage.addressing: stage.cmd for stage in repo.index.stages}
    ab, quality = params.ablations.benchmark, params.goal_quality.benchmark
    for family, benchmarks in (("injection", {ab}), ("modality", {ab}), ("goal_quality", {quality, ab}),
                               ("seeds", {quality})):
        targets = ablation_targets(params, family)
        assert set(targets) <= set(commands), (family, set(targets) - set(commands))
        ran = {b for t in targets for b in (ab, quality) if f"--benchmark {b} " in commands[t] + " "}
        assert ran == benchmarks, (family, ran)
    assert ab != quality
    assert "evaluate_ablation_goal_source@degraded" in ablation_targets(params, "goal_quality")


def test_the_training_runs_deployment_runs_gift_and_its_twin_in_every_training_run(tmp_path):
    """`gift-ablation/training-runs`: the main matrix's gift and baseline evaluations and goal_info and, per extra
    training seed, those of the runs fine-tuned at it; every name a stage DVC resolves from params with that
    seed. With no extra seed it fails naming the key."""
    import shutil
    import subprocess

    import yaml
    from dvc.repo import Repo

    from flows.dvc_tasks import ablation_targets
    from gift_core.config import load_params, validate_params

    root = Path(__file__).resolve().parent.parent
    with pytest.raises(ValueError, match="extra_training_seeds is empty"):
        ablation_targets(load_params(root / "params.yaml"), "training_runs")
    raw = yaml.safe_load((root / "params.yaml").read_text())
    raw["extra_training_seeds"] = [1]
    params = validate_params(raw)
    subprocess.run(["dvc", "init", "--no-scm", "-q"], cwd=tmp_path, check=True)
    shutil.copy(root / "dvc.yaml", tmp_path)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    with Repo(str(tmp_path)) as repo:   # addressed from the working directory: `<path>/dvc.yaml:<name>`
        commands = {stage.addressing.split(":")[-1]: stage.cmd for stage in repo.index.stages}
    targets = ablation_targets(params, "training_runs")
    cells = len(params.backbones) * len(params.evaluate.benchmarks)
    pairs = cells * len(params.finetune.variants)
    assert set(targets) <= set(commands) and len(set(targets)) == 2 * pairs + 2 * cells, set(targets) - set(commands)
    reruns = [t for t in targets if t.startswith(("evaluate_training_run@", "goal_info_training_run@"))]
    assert len(reruns) == pairs + cells and all("--training-seed 1" in commands[t] for t in reruns)
    assert f"finetune_training_run@mini-cogact-gift-{params.evaluate.benchmarks[0]}-1" in commands


def test_an_ablation_deployment_names_each_stage_once_where_the_two_scopes_meet():
    """Where the ablations and the goal-quality tables share benchmark and backbone, the goal-quality family's
    GIFT run and its editor-goal run are in both scopes: named once each."""
    import copy

    import yaml

    from flows.dvc_tasks import ablation_targets
    from gift_core.config import validate_params

    raw = copy.deepcopy(yaml.safe_load((Path(__file__).resolve().parent.parent / "params.yaml").read_text()))
    raw["ablations"].update(benchmark="tabletop", backbone="mini-cogact", setting="visual_matching",
                            goal_sources=["degraded"])
    raw["goal_quality"].update(benchmark="tabletop", backbone="mini-cogact", sources=["susie"])
    targets = ablation_targets(validate_params(raw), "goal_quality")
    assert "evaluate@mini-cogact-gift-tabletop" in targets and "evaluate_ablation_goal_source@degraded" in targets
    assert len(targets) == len(set(targets)), targets


@pytest.mark.slow   # imports peft (torch, transformers) in a fresh process
def test_the_peft_deprecation_notice_is_quiet_in_the_stage_environment():
    from importlib.metadata import version

    from packaging.version import Version

    if Version(version("transformers")) >= Version("5.6"):
        pytest.skip("transformers >= 5.6: PEFT no longer warns; drop the filter in tasks/cli.py")
    from tasks.cli import STAGE_ENV

    env = {**os.environ, "PYTHONWARNINGS": STAGE_ENV["PYTHONWARNINGS"]}
    quiet = subprocess.run([sys.executable, "-c", "import peft"], env=env, capture_output=True, text=True)
    assert quiet.returncode == 0 and "Support for Transformers" not in quiet.stderr, quiet.stderr


# Imported by every Python process of the test's subprocesses: DVC's YAML dumper writes the first half of
# dvc.lock, then the process is SIGKILLed, as a pipeline killed while DVC updates the lock.
DIE_IN_LOCK_DUMP = """
import os, signal
from dvc.utils.serialize import _yaml
real = _yaml._dump
def dying(data, stream):
    if os.environ.get("DIE_IN_LOCK_DUMP") and "lock" in os.path.basename(getattr(stream, "name", "")):
        import io
        text = io.StringIO(); real(data, text)
        stream.write(text.getvalue()[: len(text.getvalue()) // 2]); stream.flush()
        os.kill(os.getpid(), signal.SIGKILL)
    return real(data, stream)
_yaml._dump = dying
"""


def test_a_kill_while_dvc_updates_its_lock_leaves_the_last_complete_lock(tmp_path):
    """DVC 3.67 rewrites dvc.lock in place (`open(path, "w+")`): a kill in that window left it truncated, and the
    next `dvc repro` failed validating it (test_kill on an AVX512 EPYC). The pipeline's `dvc repro` writes it in
    one rename: the old complete lock survives, and the next repro runs the stage again."""
    repo, hook = tmp_path / "repo", tmp_path / "hook"
    repo.mkdir(), hook.mkdir()
    (hook / "sitecustomize.py").write_text(DIE_IN_LOCK_DUMP)
    (repo / "dvc.yaml").write_text("stages:\n  a: {cmd: echo a > a.txt, outs: [a.txt]}\n"
                                   "  b: {cmd: echo b > b.txt, outs: [b.txt]}\n")
    env = {**os.environ, "PYTHONPATH": str(hook)}   # the hook only: the command finds the project itself
    subprocess.run(["dvc", "init", "--no-scm", "-q"], cwd=repo, check=True, env=env)
    subprocess.run(repro_command("a"), cwd=repo, check=True, env=env, capture_output=True)
    complete = (repo / "dvc.lock").read_text()
    killed = subprocess.run(repro_command("b"), cwd=repo, env={**env, "DIE_IN_LOCK_DUMP": "1"}, capture_output=True)
    assert killed.returncode == -9, killed   # the hook did kill it inside the lock update
    assert (repo / "dvc.lock").read_text() == complete
    assert locked_outs("a", repo / "dvc.lock") and locked_outs("b", repo / "dvc.lock") is None
    again = subprocess.run(repro_command("b"), cwd=repo, env=env, capture_output=True, text=True)
    assert again.returncode == 0 and "Running stage 'b'" in again.stdout, again
    assert locked_outs("b", repo / "dvc.lock")
