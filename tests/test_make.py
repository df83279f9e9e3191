"""The Makefile's targets do what the README says they do, read from `make -n` (nothing runs)."""

import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# Diagnostics, not speed benches: they read a finished pipeline's outputs (editor_ceiling, vae_recipe,
# editor_steps), need a pipeline repo named on the command line (stage_startup) or train policies for hours
# (goal_ladder, localization_probe), so `make bench` must skip them.
DIAGNOSTIC_BENCHES = {"editor_ceiling.py", "vae_recipe.py", "editor_steps.py", "goal_ladder.py",
                      "localization_probe.py", "stage_startup.py"}


def benches_run_by_make_bench() -> set[str]:
    dry_run = subprocess.run(["make", "-n", "bench"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    (loop,) = [line for line in dry_run.splitlines() if line.startswith("for b in")]
    return {Path(b).name for b in re.findall(r"bench/\w+\.py", loop)}


def test_make_bench_runs_every_speed_bench_and_no_diagnostic():
    every_bench = {p.name for p in (REPO / "bench").glob("*.py")}
    assert DIAGNOSTIC_BENCHES <= every_bench
    assert benches_run_by_make_bench() == every_bench - DIAGNOSTIC_BENCHES
    for name in DIAGNOSTIC_BENCHES:   # the marker the Makefile selects on
        assert "# bench: diagnostic" in (REPO / "bench" / name).read_text(), name


def test_every_bench_make_bench_runs_needs_no_argument():
    """`make bench` runs each with no arguments: a required option would stop the loop (stage_startup's --repo did)."""
    for name in benches_run_by_make_bench():
        assert "required=True" not in (REPO / "bench" / name).read_text(), name


def test_the_train_speed_bench_trains_through_fit():
    """bench/train_speed.py feeds `fit` synthetic frames: they must keep `fit`'s data contract (its
    fingerprint() stopped the bench once)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("train_speed", REPO / "bench" / "train_speed.py")
    train_speed = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(train_speed)
    seconds, loss = train_speed.run("mini-openvla", "finetune", "float32", 2)
    assert seconds > 0 and loss == loss   # trained: a finite loss


def test_make_pipeline_with_a_profile_merges_it_into_params_first():
    def commands(*args):
        out = subprocess.run(["make", "-n", "pipeline", *args], cwd=REPO, capture_output=True, text=True, check=True)
        return [line for line in out.stdout.splitlines() if "tasks.cli" in line]

    plain, profiled = commands(), commands("PROFILE=goal_hidden")
    assert plain[-1].endswith("python -m tasks.cli pipeline") and profiled[-1] == plain[-1]
    assert "tasks.cli use-profile goal_hidden" in profiled[-2]
    assert not any("use-profile" in line for line in plain)


def test_a_stage_run_outside_make_gets_the_environment_the_makefile_exports():
    """`gift run-stage` from a shell (no make) fills in tasks.cli.STAGE_ENV: it must hold every variable the
    Makefile exports for the stages, with its value. Prefect's 20 s ephemeral-server start-up default was
    missing there, and an evaluate run by hand on two loaded cores failed with "Timed out while attempting to
    connect to ephemeral Prefect API server"."""
    from tasks.cli import STAGE_ENV

    exported = dict(re.findall(r"^export (\w+) *[:?]?= *(.*?) *$", (REPO / "Makefile").read_text(), re.M))
    exported.pop("PYTHONPATH")   # `python -m tasks.cli` puts the repository on sys.path itself
    assert exported, "no exports found in the Makefile"
    for name, value in exported.items():
        assert name in STAGE_ENV, name
        assert STAGE_ENV[name] == value.replace("$(CURDIR)", str(Path.cwd())), name
