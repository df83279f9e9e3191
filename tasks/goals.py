"""Stages goal_scorer and goals@source(-seed) over gift_core.goals and gift_core.editor.

Goal generation fans out as mapped Prefect tasks over shards of the evaluation episodes; every shard
writes into the same content-addressed cache (entries are written atomically, so shards never clash).
"""

from __future__ import annotations

import functools
import threading
import time

import mlflow
from prefect import flow, task, unmapped
from prefect.cache_policies import NO_CACHE

from gift_core import paths
from gift_core.config import Params
from gift_core.editor.data import load_triples
from gift_core.editor.filter import save_scorer, train_scorer
from gift_core.editor.sources import SourceContext, build_source
from gift_core.evaluate import eval_specs
from gift_core.goals import episode_requests, generate_goals, save_goal_index, seconds_per_goal
from tasks.editor import train_triples, editor_base
from tasks.evaluate import shard
from tasks.runners import task_runner
from tasks.tracking import stage_run, write_metrics


@functools.cache
def loading_lock() -> threading.Lock:
    """diffusers builds models on accelerate's meta device by patching torch globally: not thread-safe.
    (A function, not a module-level lock: a Dask runner pickles the shard task with what it refers to.)"""
    return threading.Lock()


def goal_scorer_dir():
    return paths.MODELS / "editor" / "scorer"


def source_context(params: Params) -> SourceContext:
    return SourceContext(editor=params.editor, base=editor_base(params), lora_dir=paths.editor_lora_dir(),
                         susie_dir=paths.editor_susie_dir(), degraded=params.goals.degraded,
                         candidates=params.goals.filter.candidates, scorer_dir=goal_scorer_dir())


@task(name="goal_scorer")
def goal_scorer(params: Params) -> dict:
    """ours_filtered's scorer, trained on every benchmark's training triples (the editor's training set)."""
    f = params.goals.filter
    with stage_run(params, "goal_scorer", "goal_scorer", log_params=f.model_dump()):
        triples = train_triples(params)
        scorer, metrics = train_scorer(triples.first, triples.last, triples.instructions, triples.tasks, f.hidden,
                                       f.steps, f.lr, params.seed)
        save_scorer(scorer, goal_scorer_dir())
        write_metrics(paths.metrics_path("goal_scorer", "scorer"), metrics)
        return metrics


def evaluation_specs(params: Params, source: str, seed: int, seeds: str = "evaluation") -> list:
    """The episodes whose goals an evaluate stage will read (Params.goal_scopes). `seeds`: the evaluation (test)
    range, or the validation range recipes are chosen on."""
    return [spec for benchmark, settings in params.goal_scopes(source, seed)
            for spec in eval_specs(benchmark, params.benchmarks[benchmark].task_families, settings,
                                   params.evaluate.trials_per_task, params.seed_offset_of(seeds))]


@task(name="goal-shard", task_run_name="goals {source_name} shard {shard_index}", retries=1, cache_policy=NO_CACHE)
def goal_shard(params: Params, source_name: str, seed: int, episodes: list, cache_dir: str,
               shard_index: int) -> tuple[dict, dict]:
    with loading_lock():
        source = build_source(source_name, source_context(params))
    return generate_goals(episodes, source, seed, cache_dir, progress=True)


def run_goal_shards(params: Params, source: str, seed: int, episodes: list, cache_dir: str) -> list[tuple[dict, dict]]:
    """Fan goal generation out over mapped tasks (one shard per worker) inside a flow run."""
    shards = shard(episodes, params.evaluate.workers)

    @flow(name="generate-goals", flow_run_name=f"goals {source}-{seed} ({len(shards)} shards)",
          task_runner=task_runner(params.orchestration.task_runner, len(shards)))
    def generate() -> list:
        futures = goal_shard.map(unmapped(params), unmapped(source), unmapped(seed), shards, unmapped(cache_dir),
                                 list(range(len(shards))))
        return [f.result() for f in futures]

    return generate()


@task(name="goals")
def goals(params: Params, source: str, seed: int, seeds: str = "evaluation") -> dict:
    """`seeds`: `evaluation` (the DVC stage) or `validation` (by hand, before `evaluate --seeds validation`;
    its own index, cache folder and metrics/goals_validation/, so DVC's outputs stay as they are)."""
    if source not in params.goals.sources:
        raise ValueError(f"goal source {source!r} is not in goals.sources {params.goals.sources}")
    name = paths.goal_set(source, seed, seeds)
    cache_dir = str(paths.goal_set_cache(source, seed, seeds))
    # Shards run in this process's threads: torch and MuJoCo release the GIL (expert rollouts for the gt
    # goals ran 1.5x faster in two threads than in one, measured on this 2-core machine).
    workers = params.evaluate.workers
    with stage_run(params, "goals", f"goals-{name}", tags={"goal_source": source, "goal_seed": str(seed)}):
        episodes = episode_requests(evaluation_specs(params, source, seed, seeds), params.dataset.image_size)
        started = time.perf_counter()
        parts = run_goal_shards(params, source, seed, episodes, cache_dir)
        seconds = time.perf_counter() - started
        index = {k: v for part_index, _ in parts for k, v in part_index.items()}
        save_goal_index(index, paths.goal_index_path(source, seed, seeds))
        generated = sum(stats["generated"] for _, stats in parts)
        # goal_source / goal_seed: the run's params (write_metrics logs the rest as metrics)
        metrics = {"goal_source": source, "goal_seed": seed, "episodes": len(index), "shards": len(parts),
                   "generated": generated,
                   "hits": sum(stats["hits"] for _, stats in parts), "seconds": seconds,
                   "seconds_per_goal": seconds_per_goal(index.values(), cache_dir)}  # batch-1, from the sidecars
        write_metrics(paths.metrics_path(paths.metrics_folder("goals", seeds), name), metrics)
        return metrics
