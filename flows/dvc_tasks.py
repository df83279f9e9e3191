"""Each DVC target is one Prefect task, so the Prefect UI shows stage by stage what ran, and DVC stays the cache."""

from __future__ import annotations

import os
import subprocess
import time

from prefect import get_run_logger, task

from gift_core.config import Params


class StageFailed(RuntimeError):
    pass


@task(name="dvc-repro", task_run_name="dvc repro {target}", retries=1, retry_delay_seconds=2)
def dvc_repro(target: str) -> dict:
    """`dvc repro TARGET`; a failure raises (Prefect retries it: a lock or a crashed worker can be transient)."""
    logger = get_run_logger()
    started = time.perf_counter()
    result = subprocess.run(["dvc", "repro", target], capture_output=True, text=True, env=os.environ.copy())
    seconds = time.perf_counter() - started
    tail = (result.stdout + result.stderr)[-3000:]
    if result.returncode:
        logger.error("dvc repro %s failed (%d):\n%s", target, result.returncode, tail)
        raise StageFailed(f"dvc repro {target} exited {result.returncode}:\n{tail}")
    logger.info("dvc repro %s: %.1f s\n%s", target, seconds, tail[-800:])
    return {"target": target, "seconds": seconds}


def ablation_targets(params: Params, family: str) -> list[str]:
    """The DVC targets behind one ablation table; base / gift / ours columns come with the main results."""
    backbone, benchmark = params.ablations.backbone, params.ablations.benchmark
    main = [f"evaluate@{backbone}-{policy}-{benchmark}" for policy in ("base", "gift")]
    families = {
        "injection": main + [f"evaluate_ablation@{v}" for v in params.ablations.variants if v != "no_language"],
        "modality": main + [f"evaluate_ablation@{v}" for v in params.ablations.variants if v == "no_language"],
        "goal_quality": main[1:] + [f"evaluate_goal_source@{s}" for s in params.ablations.goal_sources]
        + [f"evaluate_editor@{backbone}-{benchmark}-{s}" for s in params.evaluate.extra_goal_sources],
        "seeds": main[1:] + [f"evaluate_seed@{s}" for s in params.goals.extra_seeds],
    }
    if family not in families:
        raise ValueError(f"unknown ablation family {family!r}; valid: {sorted(families)}")
    return families[family]
