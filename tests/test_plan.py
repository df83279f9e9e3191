"""`gift plan`: the pipeline's scheduler replayed on a clock predicts what a DAG of stages takes on N cores."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from flows.plan import simulate
from test_prefect import STAMP, api_url, dvc_repo, repro_flow, span  # noqa: F401 (api_url: the server fixture)

# z -> y -> x is a chain; a and b are long and independent. The scheduler starts the stage with most stages
# downstream first (z), so on 2 cores the chain runs beside a, b after y: 5 s. Starting by name (a, b first)
# would take 6 s.
NEEDS = {"a": set(), "b": set(), "z": set(), "y": {"z"}, "x": {"y"}}
SECONDS = {"a": 3.0, "b": 3.0, "z": 1.0, "y": 1.0, "x": 1.0}


def test_the_plan_starts_stages_by_the_schedulers_priority():
    schedule = simulate(NEEDS, SECONDS, 2)
    assert schedule.start == {"z": 0, "a": 0, "y": 1, "b": 2, "x": 3}
    assert schedule.makespan == 5
    assert schedule.critical_path() == [("z", "dependency"), ("y", "dependency"), ("b", "core")]
    assert simulate(NEEDS, SECONDS, 1).makespan == sum(SECONDS.values())
    unlimited = simulate(NEEDS, SECONDS, 5)
    assert unlimited.makespan == 3 and [s for s, _ in unlimited.critical_path()] == ["z", "y", "x"]


def test_an_unmeasured_stage_counts_as_zero_and_a_bad_core_count_fails():
    assert simulate(NEEDS, {"a": 3.0}, 2).makespan == 3
    with pytest.raises(ValueError, match="cores must be >= 1"):
        simulate(NEEDS, SECONDS, 0)


def test_the_time_left_mid_run_counts_what_the_running_stages_have_left():
    """The progress bar's time left: z has finished, a has run 1 of its 3 s, y 0.5 of its 1 s. On 2 cores y
    (x waits on it) and a go on; b starts when y ends (0.5 s), x when a does (2 s): 3.5 s left."""
    from flows.plan import time_left

    pending = {"b": set(), "x": {"y"}}
    assert time_left(pending, {"a": 1.0, "y": 0.5}, SECONDS, 2) == 3.5
    assert time_left(pending, {"a": 4.0, "y": 0.5}, SECONDS, 2) == 3.0   # a overran: 0 left, so b starts now
    assert time_left({}, {}, SECONDS, 2) == 0
    assert time_left(pending, {"a": 1.0, "y": 0.5}, {}, 2) == 0   # nothing measured


def test_the_expected_seconds_leave_out_stages_that_will_not_run(tmp_path, monkeypatch):
    """A fresh clone has no stage times (no estimate); after a run, the stale stages and those downstream of
    them count their last time, an up-to-date stage with nothing stale upstream none."""
    from flows.dvc_tasks import duration_path, expected_seconds

    monkeypatch.chdir(tmp_path)
    assert expected_seconds(NEEDS, set(NEEDS)) == {}
    for stage, seconds in SECONDS.items():
        duration_path(stage).parent.mkdir(parents=True, exist_ok=True)
        duration_path(stage).write_text(json.dumps({"seconds": seconds, "started": 0.0}))
    assert expected_seconds(NEEDS, {"y", "b"}) == {"y": 1.0, "x": 1.0, "b": 3.0}


# ---- against real runs of the scheduler: DVC stages that sleep, so the core count does not change them ----

@pytest.mark.slow   # 10 `dvc repro` processes on the session's Prefect server: 40-70 s on 2 busy cores
def test_the_plan_replays_the_two_job_run_and_predicts_its_order(api_url, tmp_path, monkeypatch):
    """The stages' seconds include their `dvc repro` process start, which grows when two start together on busy
    cores (the suite's other worker): a one-job run's seconds then predicted a two-job run 17.6% short. So the
    makespan is checked on the replay of the two-job run's own seconds (what is left is the scheduler's gaps
    between a stage's end and the next start), and the one-job run predicts the order the stages start in."""
    from flows.dvc_tasks import duration_path
    from flows.plan import measured_seconds
    from tasks.cli import app

    # a and b outlast the z -> y chain by far more than a stage's start-up varies (2-4 s on busy cores): with
    # a = 4 s, a's end and y's raced, and x and b then started in either order
    sleeps = {"a": 10, "b": 10, "z": 1, "y": 1, "x": 1}
    repo = dvc_repo(tmp_path / "repo", {
        name: {"cmd": STAMP.format(sleep=sleeps[name], out=f"{name}.txt"), "outs": [f"{name}.txt"],
               **({"deps": [f"{dep}.txt" for dep in NEEDS[name]]} if NEEDS[name] else {})} for name in NEEDS})
    monkeypatch.chdir(repo)
    repro_flow(jobs=1)
    one_job, missing = measured_seconds(NEEDS)
    assert not missing
    assert sum(one_job.values()) == pytest.approx(measured_span(NEEDS, duration_path), rel=0.05)
    predicted = simulate(NEEDS, one_job, 2)
    repro_flow(jobs=2, force=True)
    measured = measured_span(NEEDS, duration_path)
    two_job = measured_seconds(NEEDS)[0]
    replayed = simulate(NEEDS, two_job, 2)
    print(f"one-job prediction / measured two-job makespan: {predicted.makespan / measured:.3f}")
    assert abs(measured - replayed.makespan) <= 0.15 * measured, (replayed.makespan, measured, two_job)
    started = {stage: span(repo / f"{stage}.txt")[0] for stage in NEEDS}
    # the order the plan says; stages it starts at the same moment (z and a, on two cores) start in either order
    wrong = [(s, t) for s in NEEDS for t in NEEDS if predicted.start[s] < predicted.start[t] and started[s] > started[t]]
    assert not wrong, (wrong, started, predicted.start)
    output = CliRunner().invoke(app, ["plan", "--cores", "2"]).output   # from the two-job run's records
    path = replayed.critical_path()
    assert "5 stages" in output and f"critical path (min): {path[0][0]} " in output, output
    assert all(stage in output.splitlines()[-1] for stage, _ in path), output


def measured_span(stages, duration_path) -> float:
    """Wall seconds from the first stage's start to the last one's end, from the scheduler's records."""
    records = [json.loads(duration_path(stage).read_text()) for stage in stages]
    return max(r["started"] + r["seconds"] for r in records) - min(r["started"] for r in records)


def test_the_wall_time_adds_the_measured_start_up_and_wrap_up(tmp_path, monkeypatch):
    from flows.dvc_tasks import PIPELINE_TIMES, record_pipeline_times
    from flows.plan import measured_overhead, report

    monkeypatch.chdir(tmp_path)
    ran = [{"stage": "z", "ran": True, "started": 100.0, "seconds": 1.0},
           {"stage": "a", "ran": True, "started": 100.5, "seconds": 3.0},
           {"stage": "y", "ran": False, "started": 90.0, "seconds": 0.2}]   # up to date: not a stage span
    assert record_pipeline_times(ran[2:], None, 2, process_started=40.0, ended=200.0) is None   # a cached no-op
    assert not PIPELINE_TIMES.exists()
    record = record_pipeline_times(ran, None, 2, process_started=40.0, ended=110.0)
    assert (record["start_up_seconds"], record["wrap_up_seconds"], record["wall_seconds"]) == (60.0, 6.5, 70.0)
    assert measured_overhead() == json.loads(PIPELINE_TIMES.read_text()) == record
    lines = report(NEEDS, {k: 60 * v for k, v in SECONDS.items()}, [], [2], measured_overhead()).splitlines()
    assert "plus 1.0 min start-up and 0.1 min wrap-up" in lines[1]
    assert lines[2].startswith("2 cores: 5.0 min of stages predicted, 6.1 min wall"), lines
