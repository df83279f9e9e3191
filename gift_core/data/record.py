"""Record expert demonstrations for a benchmark's task families (the make_dataset stage body)."""

from __future__ import annotations

import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from typing import Iterator

from tqdm.auto import tqdm

from gift_core.data.episodes import Episode
from gift_core.sim.base import EpisodeSpec
from gift_core.sim.registry import check_tasks, get_benchmark
from gift_core.sim.rollout import run_expert

MAX_ATTEMPTS_FACTOR = 2  # give up on a family after this many times the wanted episodes


def _rollout(args: tuple[EpisodeSpec, int, bool]) -> Episode:
    spec, image_size, wrist = args
    return run_expert(spec, image_size, wrist)


def record_demos(benchmark: str, families: list[str], *, setting: str, episodes_per_task: int, image_size: int,
                 seed: int, wrist_camera: bool = False, workers: int = 1) -> Iterator[Episode]:
    """Yield `episodes_per_task` successful expert episodes per family, in a fixed order.

    Seeds run `seed, seed+1, ...` per family; failed expert episodes are skipped (and more seeds tried).
    """
    check_tasks(get_benchmark(benchmark), families)
    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) if workers > 1 else None
    progress = tqdm(total=episodes_per_task * len(families), desc=f"demos {benchmark}", unit="ep")
    try:
        for family in families:
            kept = 0
            for start in range(0, MAX_ATTEMPTS_FACTOR * episodes_per_task, episodes_per_task):
                specs = [EpisodeSpec(benchmark, family, setting, seed + start + i) for i in range(episodes_per_task)]
                jobs = [(s, image_size, wrist_camera) for s in specs]
                results = pool.map(_rollout, jobs) if pool else map(_rollout, jobs)
                for episode in results:
                    if episode.success and kept < episodes_per_task:
                        kept += 1
                        progress.update(1)
                        yield episode
                if kept == episodes_per_task:
                    break
            if kept < episodes_per_task:
                raise RuntimeError(f"expert for {benchmark}/{family} succeeded on only {kept} of "
                                   f"{MAX_ATTEMPTS_FACTOR * episodes_per_task} seeds")
    finally:
        progress.close()
        if pool:
            pool.shutdown(cancel_futures=True)
