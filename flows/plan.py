"""`gift plan`: what a set of DVC targets costs on N cores before running it.

The model is the pipeline's own scheduler (flows/dvc_tasks.StageScheduler) replayed on a clock: `cores` stages
at once (what `gift pipeline` runs by default), a stage starts once every stage it depends on has finished,
and of the ready stages the one `ready_stages` puts first (most stages downstream) starts first. Each stage
takes the wall seconds its last `dvc repro` took (logs/stages/STAGE.json, written by the scheduler), so the
prediction holds for the machine and the stage concurrency those seconds were measured on; a stage that used
more cores than its slot (an evaluate stage's `evaluate.workers`) is not stretched or shrunk. The wall time adds
the pipeline's own start-up and wrap-up as the last finished `gift pipeline` measured them (logs/pipeline.json).
"""

from __future__ import annotations

import heapq
import json
from dataclasses import dataclass
from pathlib import Path

from flows.dvc_tasks import PIPELINE_TIMES, downstream_counts, duration_path, ready_stages


@dataclass
class Schedule:
    cores: int
    start: dict[str, float]
    end: dict[str, float]
    after: dict[str, tuple[str | None, str]]   # stage -> (what it waited for last, "dependency" | "core")

    @property
    def makespan(self) -> float:
        return max(self.end.values(), default=0.0)

    def critical_path(self) -> list[tuple[str, str]]:
        """The chain that sets the makespan, first stage first: from the stage that ends last, back through
        what each one waited for (the dependency that ended last, or the stage whose end freed its core)."""
        if not self.end:
            return []
        chain, stage = [], max(self.end, key=lambda s: (self.end[s], s))
        while stage is not None:
            waited_for, why = self.after[stage]
            chain.append((stage, why))
            stage = waited_for
        return chain[::-1]


def simulate(needs: dict[str, set[str]], seconds: dict[str, float], cores: int) -> Schedule:
    """List scheduling of the stage DAG `needs` (stage -> its dependencies) on `cores` slots."""
    if cores < 1:
        raise ValueError(f"cores must be >= 1, got {cores}")
    downstream = downstream_counts(needs)
    pending, running, finished = dict(needs), {}, []   # running: stage -> end time; finished: a heap
    start, end, after = {}, {}, {}
    now, freed_by = 0.0, None
    while pending or running:
        for stage in ready_stages(pending, running, downstream):
            if len(running) >= cores:
                break
            del pending[stage]
            last_dep = max(needs[stage], key=lambda d: (end[d], d), default=None)
            waited_core = freed_by is not None and (last_dep is None or end[last_dep] < now)
            after[stage] = (freed_by, "core") if waited_core else (last_dep, "dependency")
            start[stage], running[stage] = now, now + seconds.get(stage, 0.0)
            heapq.heappush(finished, (running[stage], stage))
        if not running:
            raise ValueError(f"stages wait on stages outside the graph: {sorted(pending)}")
        now, freed_by = heapq.heappop(finished)   # one stage at a time, as StageScheduler.collect
        end[freed_by] = running.pop(freed_by)
    return Schedule(cores, start, end, after)


def time_left(pending: dict[str, set[str]], running: dict[str, float], seconds: dict[str, float],
              cores: int) -> float:
    """Seconds until the last stage ends, mid-run: the `pending` stages (-> their dependencies) each take their
    `seconds`, the `running` ones (-> how long they have run) what is left of theirs (at least 0); finished
    dependencies are dropped. The pipeline's progress bar shows it (StageScheduler)."""
    left = pending.keys() | running.keys()
    needs = {stage: deps & left for stage, deps in pending.items()} | {stage: set() for stage in running}
    durations = {stage: seconds.get(stage, 0.0) for stage in pending}
    durations |= {stage: max(seconds.get(stage, 0.0) - ran, 0.0) for stage, ran in running.items()}
    return simulate(needs, durations, cores).makespan


def measured_seconds(stages, root: str | Path = ".") -> tuple[dict[str, float], list[str]]:
    """Each stage's last measured wall seconds, and the stages never measured (counted as 0)."""
    seconds, missing = {}, []
    for stage in sorted(stages):
        path = Path(root) / duration_path(stage)
        if path.exists():
            seconds[stage] = json.loads(path.read_text())["seconds"]
        else:
            missing.append(stage)
    return seconds, missing


def measured_overhead(root: str | Path = ".") -> dict | None:
    """The last finished pipeline's start-up and wrap-up (logs/pipeline.json), or None if none was recorded."""
    path = Path(root) / PIPELINE_TIMES
    return json.loads(path.read_text()) if path.exists() else None


def report(needs: dict[str, set[str]], seconds: dict[str, float], missing: list[str], cores: list[int],
           overhead: dict | None = None) -> str:
    """The predicted makespan on each number of cores and its critical path, as `gift plan` prints them; with
    `overhead` (measured_overhead), the wall time too."""
    total = sum(seconds.get(stage, 0.0) for stage in needs)
    unlimited = simulate(needs, seconds, len(needs) or 1)
    lines = [f"{len(needs)} stages, {total / 60:.1f} stage-minutes measured (logs/stages/*.json); the longest "
             f"dependency chain alone takes {unlimited.makespan / 60:.1f} min (unlimited cores)"]
    if missing:
        lines.append(f"not measured, counted as 0 s ({len(missing)}): {', '.join(missing)}")
    extra = overhead["start_up_seconds"] + overhead["wrap_up_seconds"] if overhead else None
    if overhead:
        lines.append(f"plus {overhead['start_up_seconds'] / 60:.1f} min start-up and {overhead['wrap_up_seconds'] / 60:.1f} "
                     f"min wrap-up, as the last pipeline ({overhead['targets']}, {overhead['jobs']} jobs) measured them "
                     f"({PIPELINE_TIMES})")
    for n in cores:
        schedule = simulate(needs, seconds, n)
        wall = f", {(schedule.makespan + extra) / 60:.1f} min wall" if extra is not None else ""
        lines.append(f"{n} cores: {schedule.makespan / 60:.1f} min of stages predicted{wall}, "
                     f"{total / max(schedule.makespan, 1e-9):.2f} stages at once on average")
        path = [f"{stage} {seconds.get(stage, 0.0) / 60:.1f}" + (" (after a core freed)" if why == "core" else "")
                for stage, why in schedule.critical_path()]
        lines.append("  critical path (min): " + " -> ".join(path))
    return "\n".join(lines)
