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


def demo_counts(shares: dict[str, float], episodes: int) -> dict[str, int]:
    """Split `episodes` over looks by share (largest remainder), in the mapping's order."""
    exact = {look: share * episodes for look, share in shares.items()}
    counts = {look: int(value) for look, value in exact.items()}
    for look in sorted(exact, key=lambda k: counts[k] - exact[k])[:episodes - sum(counts.values())]:
        counts[look] += 1
    return counts


def record_demos(benchmark: str, families: list[str], *, setting: str | dict[str, float], episodes_per_task: int,
                 image_size: int, seed: int, wrist_camera: bool = False, workers: int = 1) -> Iterator[Episode]:
    """Yield `episodes_per_task` successful expert episodes per family, in a fixed order.

    `setting` is one look, or the share of each family's demos recorded in each look. The j-th look's seeds
    run `seed + j * MAX_ATTEMPTS_FACTOR * episodes_per_task, +1, ...`, so no two looks share a scene;
    failed expert episodes are skipped (and more seeds tried).
    """
    check_tasks(get_benchmark(benchmark), families)
    shares = {setting: 1.0} if isinstance(setting, str) else setting
    counts = demo_counts(shares, episodes_per_task)
    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) if workers > 1 else None
    progress = tqdm(total=episodes_per_task * len(families), desc=f"demos {benchmark}", unit="ep")
    try:
        for family in families:
            for j, (look, wanted) in enumerate(counts.items()):
                first = seed + j * MAX_ATTEMPTS_FACTOR * episodes_per_task
                kept = 0
                for start in range(0, MAX_ATTEMPTS_FACTOR * wanted, max(wanted, 1)):
                    specs = [EpisodeSpec(benchmark, family, look, first + start + i) for i in range(wanted)]
                    jobs = [(s, image_size, wrist_camera) for s in specs]
                    results = pool.map(_rollout, jobs) if pool else map(_rollout, jobs)
                    for episode in results:
                        if episode.success and kept < wanted:
                            kept += 1
                            progress.update(1)
                            yield episode
                    if kept == wanted:
                        break
                if kept < wanted:
                    raise RuntimeError(f"expert for {benchmark}/{family} ({look}) succeeded on only {kept} of "
                                       f"{MAX_ATTEMPTS_FACTOR * wanted} seeds")
    finally:
        progress.close()
        if pool:
            pool.shutdown(cancel_futures=True)
