"""Benchmark names -> adapters. Modules are imported lazily so naming a benchmark costs nothing."""

from __future__ import annotations

import importlib

from gift_core.sim.base import SETTINGS, Benchmark

LIBERO = "gift_core.sim.libero:LiberoBenchmark"
# name -> ("module:Class", constructor arguments)
BENCHMARKS: dict[str, tuple[str, dict]] = {
    "tabletop": ("gift_core.sim.tabletop:TabletopBenchmark", {}),
    "metaworld": ("gift_core.sim.metaworld:MetaWorldBenchmark", {}),
    # the same tasks with the goal site hidden: only the goal image names the target (a positive control)
    "metaworld_goal_hidden": ("gift_core.sim.metaworld:MetaWorldBenchmark", {"goal_site": "hidden"}),
    "libero": (LIBERO, {"name": "libero"}),   # LiberoBenchmark's default suite (libero_goal)
    # the suites of gift_core.sim.libero.SUITES, named here without importing it (a test keeps them equal)
    **{suite: (LIBERO, {"suite": suite}) for suite in ("libero_spatial", "libero_object", "libero_goal", "libero_10")},
}


def get_benchmark(name: str) -> Benchmark:
    if name not in BENCHMARKS:
        raise ValueError(f"unknown benchmark {name!r}; valid benchmarks: {sorted(BENCHMARKS)}")
    path, arguments = BENCHMARKS[name]
    module_name, class_name = path.split(":")
    return getattr(importlib.import_module(module_name), class_name)(**arguments)


def check_tasks(benchmark: Benchmark, tasks: list[str]) -> None:
    valid = benchmark.task_names()
    unknown = [t for t in tasks if t not in valid]
    if unknown:
        raise ValueError(f"unknown task famil{'y' if len(unknown) == 1 else 'ies'} {unknown} for "
                         f"benchmark {benchmark.name!r}; valid: {valid}")


def make_env(benchmark: str, task: str, setting: str = "visual_matching", image_size: int = 128,
             wrist_camera: bool = False):
    if setting not in SETTINGS:
        raise ValueError(f"unknown setting {setting!r}; valid settings: {list(SETTINGS)}")
    bench = get_benchmark(benchmark)
    check_tasks(bench, [task])
    return bench.make_env(task, setting=setting, image_size=image_size, wrist_camera=wrist_camera)
