"""Every project module a dvc.yaml stage can import is in that stage's deps, so a code change reruns the stages
whose outputs it can change (an inference-only fix reran the fine-tune, which wrote a byte-identical model, and
the evaluations were skipped). The imports are read from the source (ast): module-level and inside functions,
and the "module:Name" strings of the registries, which are imported by name (importlib)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
import yaml

from tasks.cli import STAGES

ROOT = Path(__file__).resolve().parent.parent
PROJECT = ("gift_core", "tasks", "flows", "lerobot_policy_gift")
MODULE_NAME = re.compile(rf"^(?:{'|'.join(PROJECT)})(?:\.\w+)*(?::\w+)?$")   # a registry entry: "gift_core.x:Name"
# Imported by every stage, and not followed: they cannot change what a stage computes. A module listed here
# must stay so (a test below keeps the reasons true where it can).
NOT_DEPS = {
    "gift_core/__init__.py": "the package's docstring and version",
    "tasks/__init__.py": "the package's docstring",
    "tasks/cli.py": "the command line: parses options, calls the stage",
    "tasks/stage_flows.py": "wraps the stage in a Prefect flow run",
    "tasks/tracking.py": "MLflow bookkeeping of the stage run",
    "tasks/runners.py": "which Prefect task runner schedules the shards (threads, Dask, Ray)",
    "tasks/zygote.py": "where the stage process is forked from",
    "gift_core/config.py": "the params schema: the values are params.yaml's, which each stage's `params` track "
                           "(its registries only name what is valid)",
    "gift_core/paths.py": "where files are (dvc.yaml names the same paths as deps and outs)",
    "gift_core/atomic.py": "how a file is written (temp file, rename), not what",
}


def module_file(name: str) -> Path | None:
    base = ROOT.joinpath(*name.split("."))
    return next((f for f in (base.with_suffix(".py"), base / "__init__.py") if f.is_file()), None)


def _type_checking_only(tree: ast.Module) -> set[int]:
    """Ids of the import nodes under `if TYPE_CHECKING:` (never run)."""
    return {id(node) for block in ast.walk(tree) if isinstance(block, ast.If)
            and getattr(block.test, "id", getattr(block.test, "attr", None)) == "TYPE_CHECKING"
            for statement in block.body for node in ast.walk(statement)}


def imported_names(path: Path) -> set[str]:
    """Every project module `path` can import: import statements anywhere, and registry strings."""
    tree = ast.parse(path.read_text())
    package = list(path.relative_to(ROOT).parent.parts)
    skip = _type_checking_only(tree)
    names = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            parent = ".".join(package[:len(package) - node.level + 1] + [node.module or ""]).strip(".") \
                if node.level else node.module
            names |= {parent, *(f"{parent}.{alias.name}" for alias in node.names)}   # a name may be a module
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and MODULE_NAME.match(node.value):
            names.add(node.value.split(":")[0])
    return {name for name in names if name.split(".")[0] in PROJECT}


def stage_imports(module: str) -> set[str]:
    """The files of every project module that running `module` can import (its packages' __init__ too)."""
    found, todo = set(), [module]
    while todo:
        parts = todo.pop().split(".")
        for depth in range(1, len(parts) + 1):
            path = module_file(".".join(parts[:depth]))
            name = str(path.relative_to(ROOT)) if path else None
            if path and name not in found:
                found.add(name)
                if name not in NOT_DEPS:
                    todo += imported_names(path)
    return found - set(NOT_DEPS)


def stage_commands() -> dict[str, tuple[str, list[str]]]:
    """dvc.yaml stage -> (the tasks module its `run-stage NAME` runs, its deps as written)."""
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    commands = {}
    for name, stage in stages.items():
        body = stage.get("do", stage)
        match = re.search(r"run-stage (\w+)", body["cmd"])
        assert match, f"{name}: not a `run-stage` command: {body['cmd']}"
        commands[name] = (STAGES[match[1]].split(":")[0], body.get("deps", []))
    return commands


def covered(path: str, deps: list[str]) -> bool:
    return any(path == dep or path.startswith(dep.rstrip("/") + "/") for dep in deps)


@pytest.mark.parametrize("stage", sorted(stage_commands()))
def test_every_module_a_stage_imports_is_in_its_deps(stage):
    module, deps = stage_commands()[stage]
    missing = sorted(path for path in stage_imports(module) if not covered(path, deps))
    assert not missing, f"dvc.yaml stage {stage!r} ({module}) imports {missing}, which are not in its deps"


def test_the_import_reader_sees_what_the_issue_found_missing():
    """The evaluation reaches the policies' inference, the plugin and the goal loading; goal_info the datasets
    of train.py (issue #23: none of them was in those stages' deps)."""
    evaluate = stage_imports("tasks.evaluate")
    assert {"gift_core/policies/base.py", "gift_core/policies/cogact.py", "gift_core/policies/lerobot_family.py",
            "lerobot_policy_gift/gift.py", "gift_core/goals.py"} <= evaluate, sorted(evaluate)
    assert "gift_core/train.py" in stage_imports("tasks.goal_info")
    assert not {"gift_core/editor/sources.py", "gift_core/config.py"} & evaluate   # TYPE_CHECKING; not followed


def test_modules_left_out_of_deps_exist_and_compute_nothing():
    """They exist, and none imports a numeric library at module level (a sign that it computes results)."""
    numeric = {"torch", "numpy", "mujoco", "diffusers", "lerobot", "scipy"}
    for name in NOT_DEPS:
        tree = ast.parse((ROOT / name).read_text())
        imported = {alias.name.split(".")[0] for node in tree.body if isinstance(node, ast.Import)
                    for alias in node.names}
        imported |= {node.module.split(".")[0] for node in tree.body
                     if isinstance(node, ast.ImportFrom) and node.module}
        assert not imported & numeric, (name, imported & numeric)


def test_dvcignore_leaves_bytecode_out_of_the_hashed_deps():
    """Stages running side by side write .pyc files into folders other stages hash (spurious reruns)."""
    from dvc.repo import Repo

    with Repo(str(ROOT)) as repo:
        ignore = repo.dvcignore
        for path in ("gift_core/policies/__pycache__", "gift_core/__pycache__/report.cpython-312.pyc",
                     "gift_core/stray.pyc"):
            assert ignore.is_ignored(repo.fs, str(ROOT / path)), path
        assert not ignore.is_ignored(repo.fs, str(ROOT / "gift_core/report.py"))


def test_a_benchmark_training_budget_is_not_a_param_of_its_recording_stages():
    """A benchmark's pretrain / finetune budgets and evaluation settings are read by the training and evaluation
    stages only: were they params of make_dataset, a fine-tune budget change would record the demos again
    (24 min for Meta-World on a 2-core host), and split and features would follow if the bytes moved; nor is
    its fine-tune budget a param of its base's pretrain or of the base's evaluation."""
    from dvc.repo import Repo

    with Repo(str(ROOT)) as repo:
        stages = {stage.addressing: stage for stage in repo.index.stages}
    benchmarks = yaml.safe_load((ROOT / "params.yaml").read_text())["benchmarks"]
    for name in benchmarks:
        untouched = [f"benchmarks.{name}.{key}" for key in ("pretrain", "finetune", "settings")]
        for stage in (f"make_dataset@{name}", f"split@{name}", f"features@{name}"):
            tracked = [param for dep in stages[stage].deps if hasattr(dep, "params") for param in dep.params or []]
            leaked = [key for key in untouched for param in tracked
                      if key == param or key.startswith(param + ".")]
            assert not leaked, f"{stage} tracks {tracked}, which cover {leaked}"
        recording = [param for dep in stages[f"make_dataset@{name}"].deps if hasattr(dep, "params")
                     for param in dep.params or []]
        assert f"benchmarks.{name}.demos" in recording and f"benchmarks.{name}.task_families" in recording, recording
        for stage in (s for s in stages if s.startswith("pretrain@") and s.endswith(f"-{name}")):   # nor the base's
            tracked = [param for dep in stages[stage].deps if hasattr(dep, "params") for param in dep.params or []]
            assert f"benchmarks.{name}.pretrain" in tracked, tracked
            assert not any(f"benchmarks.{name}.finetune".startswith(param + ".") for param in tracked), tracked
        for stage in (s for s in stages if s.startswith("evaluate@") and s.endswith(f"-base-{name}")):   # nor its evaluation
            tracked = [param for dep in stages[stage].deps if hasattr(dep, "params") for param in dep.params or []]
            assert {f"benchmarks.{name}.task_families", f"benchmarks.{name}.settings"} <= set(tracked), tracked
            assert not any(f"benchmarks.{name}.finetune".startswith(param + ".") for param in tracked), tracked
