"""Each DVC stage is one Prefect task, so the Prefect UI shows stage by stage what ran, and DVC stays the cache.

`repro` runs a set of targets' stages as the DAG that dvc.yaml defines, up to `jobs` stages at once: each is
`dvc repro --single-item STAGE` once every stage it depends on has finished. DVC releases its repository lock
while a stage's command runs (two `dvc repro` of independent stages overlap; only the dvc.lock updates take
turns, `--wait-for-lock`), so on 2 cores two single-process stages (training, editors, datasets) run side by
side instead of one after the other. One `dvc status` first skips the stages that are up to date and have no
stage upstream whose outputs changed, so a cached run starts no stage process. Whether a stage changed its
outputs is read from DVC's own record, its `outs` in dvc.lock before and after: a run and a restore from DVC's
run-cache both change them, a rerun that writes the same bytes does not. Each stage's output goes to
logs/stages/STAGE.log as it runs; the pipeline's Prefect log gets its tail, progress bars cut to a line per tenth.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path

from prefect import get_run_logger, task
from prefect.futures import as_completed
from tqdm.auto import tqdm

from gift_core.atomic import write_file
from gift_core.config import Params
from tasks.lifetime import terminated_with_parent

LOG_DIR = Path("logs") / "stages"


class StageFailed(RuntimeError):
    """A stage failed, or the pipeline was stopped; carries what had been done by then."""

    def __init__(self, message: str, results: list[dict] = (), failed: list[str] = (), not_run: list[str] = (),
                 stopped: bool = False) -> None:
        super().__init__(message)
        self.results, self.failed, self.not_run, self.stopped = list(results), list(failed), list(not_run), stopped


class _Running:
    """The process groups of the stages running now, so that a stopped pipeline stops them all."""

    def __init__(self) -> None:
        self.processes: set[subprocess.Popen] = set()
        self.lock = threading.Lock()
        self.stopping = threading.Event()

    @contextlib.contextmanager
    def track(self, process: subprocess.Popen):
        with self.lock:
            self.processes.add(process)
        try:
            yield
        finally:
            with self.lock:
                self.processes.discard(process)

    def stop(self, signum: int) -> None:
        self.stopping.set()
        with self.lock:
            for process in self.processes:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(process.pid, signum)


RUNNING = _Running()


def _retry_unless_stopping(task, task_run, state) -> bool:
    return not RUNNING.stopping.is_set()


def repro_command(stage: str, force: bool = False) -> list[str]:
    """The `dvc repro` of one stage, waiting its turn for DVC's repository lock; dvc.lock is written in one
    rename (flows/atomic_dvc.py), so a kill during its update leaves the last complete one. The environment
    stays this process's: a PYTHONPATH of its own would keep the stages out of the zygote (tasks/zygote.py)."""
    return [sys.executable, str(Path(__file__).with_name("atomic_dvc.py")), "--wait-for-lock", "repro",
            "--single-item", *(["--force"] if force else []), stage]


@task(name="dvc-repro", task_run_name="dvc repro {stage}", retries=1, retry_delay_seconds=2,
      retry_condition_fn=_retry_unless_stopping)
def dvc_repro(stage: str, force: bool = False) -> dict:
    """`dvc repro --single-item STAGE` in its own process group, its output in logs/stages/STAGE.log; a failure
    raises (Prefect retries it once: a crashed worker can be transient; not after a stop)."""
    logger = get_run_logger()
    log = LOG_DIR / f"{stage}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    command = repro_command(stage, force)
    before = locked_outs(stage)
    started, wall = time.perf_counter(), time.time()
    with open(log, "w") as out:
        process = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                                   **terminated_with_parent())   # a killed pipeline leaves no `dvc repro`
        with RUNNING.track(process):
            code = process.wait()
    seconds = time.perf_counter() - started
    text = readable_log(log.read_text(errors="replace"))
    if not code and "Running stage" in text:   # what `gift plan` predicts from (a cached no-op keeps the last)
        write_file(duration_path(stage), json.dumps({"stage": stage, "seconds": seconds, "started": wall}))
    if code:
        logger.error("dvc repro %s failed (%d), log %s:\n%s", stage, code, log, text[-3000:])
        raise StageFailed(f"dvc repro {stage} exited {code} (log: {log}):\n{text[-3000:]}")
    logger.info("dvc repro %s: %.1f s\n%s", stage, seconds, text[-800:])
    # `ran` / `restored` are for the terminal; what decides for the dependents is `changed`, read from dvc.lock
    return {"stage": stage, "seconds": seconds, "started": wall, "ran": "Running stage" in text,
            "restored": "is cached - skipping run" in text, "changed": locked_outs(stage) != before,
            "log": str(log)}


def locked_outs(stage: str, lock: Path = Path("dvc.lock")):
    """The outputs (paths and hashes) that dvc.lock records for `stage`; None if it records none, or if the file
    cannot be read (missing, or half written by a plain `dvc`, which writes it in place; the pipeline's `dvc` writes
    it in one rename). None reads as a change: at most a `dvc repro` of a dependent that finds it up to date."""
    import yaml

    try:
        entry = yaml.load(lock.read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))["stages"][stage]
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return None
    return entry.get("outs")


def readable_log(text: str) -> str:
    """A stage log as a log viewer should show it: a progress bar's carriage-return updates become a line per
    tenth of the way and its last state, not one line per update."""
    lines = []
    for line in text.split("\n"):
        updates = [update for update in line.split("\r") if update.strip()]
        kept, tenth = [], None
        for update in updates:
            percent = re.search(r"(\d+)%\|", update)
            step = int(percent.group(1)) // 10 if percent else None
            if step is None or step != tenth:
                kept.append(update)
            tenth = step
        if updates and kept[-1] is not updates[-1]:
            kept.append(updates[-1])
        lines.extend(kept or [""])
    return "\n".join(lines)


def duration_path(stage: str) -> Path:
    """logs/stages/STAGE.json: the wall seconds of the stage's last `dvc repro` that ran its command."""
    return LOG_DIR / f"{stage}.json"


PIPELINE_TIMES = Path("logs") / "pipeline.json"


def record_pipeline_times(results: list[dict], targets, jobs: int, process_started: float,
                          ended: float | None = None) -> dict | None:
    """logs/pipeline.json, for `gift plan`: a finished pipeline's wall time outside its stages, i.e. the start-up
    before the first stage (imports, Prefect, MLflow, the zygote's preload, `dvc status`) and the wrap-up after
    the last. Nothing is written when no stage ran (a cached no-op says nothing about a real run)."""
    spans = [(r["started"], r["started"] + r["seconds"]) for r in results if r.get("ran") and "started" in r]
    if not spans:
        return None
    ended = time.time() if ended is None else ended
    first, last = min(s for s, _ in spans), max(e for _, e in spans)
    record = {"targets": targets or "all", "jobs": jobs, "stages_ran": len(spans), "wall_seconds": ended - process_started,
              "start_up_seconds": first - process_started, "wrap_up_seconds": max(ended - last, 0.0),
              "process_started": process_started, "ended": ended}
    write_file(PIPELINE_TIMES, json.dumps(record, indent=1))
    return record


def stage_graph(targets: list[str] | None = None, root: str = ".") -> dict[str, set[str]]:
    """stage -> the stages it depends on, over `targets` and everything upstream of them (all stages if None)."""
    import networkx as nx
    from dvc.repo import Repo

    with Repo(root) as repo:
        graph = repo.index.graph   # an edge goes from a stage to a stage it depends on
        if targets:
            wanted = set()
            for target in targets:
                for stage in repo.stage.collect(target):
                    wanted |= {stage} | nx.descendants(graph, stage)
        else:
            wanted = set(graph.nodes)
        return {s.addressing: {d.addressing for d in graph.successors(s)} for s in wanted}


def changed_stages(stages: list[str], root: str = ".") -> set[str]:
    """The stages `dvc status` finds out of date (changed dependencies, params or command, missing outputs)."""
    import json

    result = subprocess.run(["dvc", "status", "--json", *stages], cwd=root, capture_output=True, text=True)
    if result.returncode:
        raise StageFailed(f"dvc status exited {result.returncode}:\n{result.stderr[-3000:]}")
    return {name.split(":")[-1] for name in json.loads(result.stdout or "{}")}


def default_jobs() -> int:
    """$GIFT_PIPELINE_JOBS, else one stage per core."""
    value = os.environ.get("GIFT_PIPELINE_JOBS")
    if not value:
        return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    if not value.isdigit() or int(value) < 1:
        raise ValueError(f"GIFT_PIPELINE_JOBS must be a whole number >= 1, got {value!r}")
    return int(value)


def repro(targets: list[str] | None = None, jobs: int | None = None, force: bool = False,
          while_running: Callable[[], AbstractContextManager] = nullcontext) -> list[dict]:
    """Bring `targets` (default: every stage) up to date, running up to `jobs` stages at once (see the module
    docstring). Call it inside a flow. `while_running` (the stage zygote) is entered only if a stage is stale.
    Returns one record per stage (`ran` False for the up-to-date ones).
    On a failure no new stage starts, the running ones finish, and StageFailed is raised. SIGTERM / SIGINT
    (caught when called from the main thread) reach every running stage's process group."""
    jobs = jobs or default_jobs()
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    needs = stage_graph(targets)
    stale = set(needs) if force else changed_stages(sorted(needs))
    with while_running() if stale else nullcontext():   # nothing to run: nothing to start for it
        return StageScheduler(needs, stale, jobs, force).run()


class StageScheduler:
    """Runs a stage DAG: a stage starts once everything it depends on is done; of the ready ones, the one with
    the most stages downstream first."""

    def __init__(self, needs: dict[str, set[str]], stale: set[str], jobs: int, force: bool) -> None:
        self.needs, self.stale, self.jobs, self.force = needs, stale, jobs, force
        self.downstream = downstream_counts(needs)
        self.pending, self.running = dict(needs), {}
        self.results: list[dict] = []
        self.changed: set[str] = set()   # the stages whose outputs changed (their dependents must ask DVC)
        self.failed: list[str] = []
        self.started: dict[str, float] = {}
        self.expected = expected_seconds(needs, set(needs) if force else stale)

    def run(self) -> list[dict]:
        # the bar counts the stages DVC runs (or checks); the up-to-date ones leave its total
        # no tqdm ETA (stages differ in length by 1000x): the time left comes from the last run's stage times
        self.bar = tqdm(total=len(self.needs), desc="stages", unit="stage",
                        bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]")
        previous = _forward_signals()
        try:
            while self.pending or self.running:
                self.start_ready()
                if not self.running:
                    break   # a failure or a stop: nothing more starts
                self.collect(next(as_completed(list(self.running.values()))))
        finally:
            self.bar.close()
            _restore_signals(previous)
        stopped = RUNNING.stopping.is_set()
        if stopped or self.failed or self.pending:
            what = (f"stopped: {sorted(self.failed)} were running" if stopped
                    else f"stage(s) failed: {self.failed}")
            raise StageFailed(f"{what}; not run: {sorted(self.pending)}", self.results, self.failed,
                              sorted(self.pending), stopped)
        return self.results

    def start_ready(self) -> None:
        """Skip the ready stages that are up to date and start the others while a slot is free, until none is
        ready (a skipped stage can make its dependents ready)."""
        skipped = True
        while skipped and not self.failed and not RUNNING.stopping.is_set():
            skipped = False
            for stage in ready_stages(self.pending, self.running.keys(), self.downstream):
                if stage not in self.stale and not self.needs[stage] & self.changed:
                    del self.pending[stage]   # up to date, and nothing upstream of it changed its outputs
                    self.results.append({"stage": stage, "seconds": 0.0, "ran": False, "restored": False,
                                         "changed": False, "log": None})
                    self.bar.total -= 1
                    self.show_counts()
                    skipped = True
                elif len(self.running) < self.jobs:
                    del self.pending[stage]
                    self.running[stage] = dvc_repro.submit(stage, self.force)
                    self.started[stage] = time.monotonic()

    def collect(self, future) -> None:
        stage = next(s for s, f in self.running.items() if f is future)
        del self.running[stage]
        self.bar.update()
        try:
            result = future.result()
        except Exception as error:   # failed after its retry: the running ones finish, nothing new starts
            self.failed.append(stage)
            self.bar.write(f"FAILED {stage}: {error}")
            return
        self.results.append(result)
        self.show_counts()
        if result["changed"]:
            self.changed.add(stage)
        if result["ran"]:
            self.bar.write(f"Running stage '{stage}': done in {result['seconds']:.0f} s (log: {result['log']})")
        elif result["restored"]:
            self.bar.write(f"Restored stage '{stage}' from DVC's run-cache (log: {result['log']})")

    def show_counts(self) -> None:
        counts = [f"{n} {what}" for what, n in outcome_counts(self.results).items() if n]
        if self.expected:
            from flows.plan import time_left

            now = time.monotonic()
            left = time_left(self.pending, {s: now - self.started[s] for s in self.running}, self.expected, self.jobs)
            counts.append(f"about {tqdm.format_interval(left)} left (last run's stage times)")
        self.bar.set_postfix_str(", ".join(counts), refresh=True)


def expected_seconds(needs: dict[str, set[str]], stale: set[str]) -> dict[str, float]:
    """The last measured wall seconds (logs/stages/) of each stage that may run: a stale one or one downstream
    of it (an up-to-date stage whose inputs stay takes 0 s). Empty when none was measured (a fresh clone)."""
    from flows.plan import measured_seconds

    may_run = {stage for stage in needs if stage in stale or _ancestors(stage, needs) & stale}
    return measured_seconds(may_run)[0]


def outcome_counts(results: list[dict]) -> dict[str, int]:
    """How many stages ran, were restored from DVC's run-cache, or were up to date (checked by DVC or skipped)."""
    ran = sum(r["ran"] for r in results)
    restored = sum(r["restored"] for r in results)
    return {"ran": ran, "restored": restored, "up to date": len(results) - ran - restored}


def summary(results: list[dict], failed: list[str] = (), not_run: list[str] = ()) -> str:
    """One line for the end of a pipeline run: what ran, what was restored or up to date, what failed, and where
    the logs are."""
    counts = outcome_counts(results)
    ran = [r["stage"] for r in results if r["ran"]]
    parts = [f"ran {counts['ran']}" + (f" ({', '.join(ran[:6])}{', ...' if len(ran) > 6 else ''})" if ran else ""),
             f"restored {counts['restored']} from DVC's run-cache", f"{counts['up to date']} up to date"]
    if failed:
        parts.append(f"failed {len(failed)} ({', '.join(sorted(failed))})")
    if not_run:
        parts.append(f"not run {len(not_run)}")
    return f"stages: {'; '.join(parts)}. Logs: {LOG_DIR}/<stage>.log"


def downstream_counts(needs: dict[str, set[str]]) -> dict[str, int]:
    """stage -> how many stages depend on it, directly or not: the scheduler's priority."""
    downstream = {stage: 0 for stage in needs}
    for stage in needs:
        for upstream in _ancestors(stage, needs):
            downstream[upstream] += 1
    return downstream


def ready_stages(pending: dict[str, set[str]], running, downstream: dict[str, int]) -> list[str]:
    """The pending stages that depend on no pending or running stage, in the order they start: the most
    stages downstream first, then by name. `gift plan` (flows/plan.py) predicts with the same rule."""
    blocked = pending.keys() | set(running)
    return sorted((s for s, deps in pending.items() if not deps & blocked), key=lambda s: (-downstream[s], s))


def _ancestors(stage: str, needs: dict[str, set[str]]) -> set[str]:
    """Every stage `stage` depends on, directly or not."""
    seen, todo = set(), list(needs[stage])
    while todo:
        upstream = todo.pop()
        if upstream not in seen:
            seen.add(upstream)
            todo.extend(needs.get(upstream, ()))
    return seen


def _forward_signals() -> dict:
    RUNNING.stopping.clear()
    if threading.current_thread() is not threading.main_thread():
        return {}

    def forward(signum, frame):
        RUNNING.stop(signum)

    return {sig: signal.signal(sig, forward) for sig in (signal.SIGTERM, signal.SIGINT)}


def _restore_signals(previous: dict) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)


def ablation_targets(params: Params, family: str) -> list[str]:
    """The DVC targets behind one ablation table; base / gift / ours columns come with the main results."""
    def main(section) -> list[str]:
        return [f"evaluate@{section.backbone}-{policy}-{section.benchmark}" for policy in ("base", "gift")]

    def editor(section) -> list[str]:
        return [f"evaluate_editor@{section.backbone}-{section.benchmark}-{s}" for s in params.evaluate.extra_goal_sources]

    ab, quality = params.ablations, params.goal_quality
    families = {
        "injection": main(ab) + [f"evaluate_ablation@{v}" for v in ab.variants if v != "no_language"],
        "modality": main(ab) + [f"evaluate_ablation@{v}" for v in ab.variants if v == "no_language"],
        "goal_quality": main(quality)[1:] + [f"evaluate_goal_source@{s}" for s in quality.sources] + editor(quality)
        + ((main(ab)[1:] + [f"evaluate_ablation_goal_source@{s}" for s in ab.goal_sources] + editor(ab))
           if ab.goal_sources else []),
        "seeds": main(quality)[1:] + [f"evaluate_seed@{s}" for s in params.goals.extra_seeds],
        # GIFT and its twin in every training run: the main matrix's, then extra_training_seeds'
        "training_runs": [f"{stage}@{backbone}-{variant}-{benchmark}{suffix}"
                          for stage, suffix in [("evaluate", ""), *(("evaluate_training_run", f"-{s}")
                                                                    for s in params.extra_training_seeds)]
                          for backbone in params.backbones for variant in params.finetune.variants
                          for benchmark in params.evaluate.benchmarks]
        + [f"{stage}@{backbone}-{benchmark}{suffix}"   # and whether GIFT reads its goal in each run
           for stage, suffix in [("goal_info", ""), *(("goal_info_training_run", f"-{s}")
                                                      for s in params.extra_training_seeds)]
           for backbone in params.backbones for benchmark in params.evaluate.benchmarks],
    }
    if family not in families:
        raise ValueError(f"unknown ablation family {family!r}; valid: {sorted(families)}")
    if family == "training_runs" and not params.extra_training_seeds:
        raise ValueError("ablation family training_runs: extra_training_seeds is empty; set it in params.yaml "
                         "(e.g. [1]) for further training runs of gift and baseline")
    return list(dict.fromkeys(families[family]))   # once each, where the two scopes meet
