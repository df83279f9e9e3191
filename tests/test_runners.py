"""The mapped rollout and goal shards on a Dask cluster of two worker processes (prefect-dask's DaskTaskRunner)
give the same metrics as on the thread runner. The cluster is one LocalCluster that both flows join through
$GIFT_DASK_ADDRESS (one start, and its workers import torch once for both); the runner a flow builds without it
(a LocalCluster of `evaluate.workers` processes of its own) is checked by its arguments."""

from pathlib import Path

import numpy as np
import pytest
import torch
from prefect.settings import PREFECT_API_URL, temporary_settings

from gift_core.config import load_params
from gift_core.evaluate import eval_specs
from gift_core.goals import episode_requests, load_goals, save_goal_index
from gift_core.policies import make_policy
from policy_data import SMALL
from tasks.evaluate import run_rollouts
from tasks.goals import run_goal_shards
from tasks.runners import task_runner

ROOT = Path(__file__).resolve().parents[1]


def shard_results(params, out: Path, specs, episodes, policy_dir: Path):
    """(goal shards, goal images, rollout records) of the gt goal shards and the rollout shards."""
    parts = run_goal_shards(params, "gt", 42, episodes, str(out / "cache"))
    save_goal_index({k: v for part_index, _ in parts for k, v in part_index.items()}, out / "index.json")
    return len(parts), load_goals(out / "index.json", out / "cache"), run_rollouts(params, str(policy_dir), specs, None)["records"]


def with_runner(params, name: str):
    return params.model_copy(update={"orchestration": params.orchestration.model_copy(update={"task_runner": name})})


@pytest.mark.slow   # about 60-90 s on 2 cores: a Dask cluster, two Prefect flows per runner, spawned rollout workers
def test_rollout_and_goal_shards_match_on_dask_and_threads(prefect_api, tmp_path, monkeypatch):
    pytest.importorskip("prefect_dask")
    params = load_params(ROOT / "params.yaml", "smoke")
    assert params.evaluate.workers == 2
    specs = eval_specs("tabletop", ["pick", "drawer"], ["visual_matching"], 1, 100_000)
    torch.manual_seed(0)
    make_policy("mini-cogact", **{**SMALL, "state_dim": 7}).save_pretrained(tmp_path / "policy")
    episodes = episode_requests(specs, params.dataset.image_size, progress=False)
    results = {}
    from distributed import LocalCluster

    monkeypatch.delenv("GIFT_DASK_ADDRESS", raising=False)
    assert task_runner("dask", 2).cluster_kwargs == {"n_workers": 2, "threads_per_worker": 1}   # and no daemons
    monkeypatch.setenv("PREFECT_API_URL", prefect_api)   # the Dask workers' processes read it too
    with LocalCluster(n_workers=2, threads_per_worker=1) as cluster, temporary_settings({PREFECT_API_URL: prefect_api}):
        monkeypatch.setenv("GIFT_DASK_ADDRESS", cluster.scheduler_address)
        for runner in ("thread", "dask"):
            results[runner] = shard_results(with_runner(params, runner), tmp_path / runner, specs, episodes,
                                            tmp_path / "policy")
    (thread_shards, thread_goals, thread_records), (dask_shards, dask_goals, dask_records) = results.values()
    assert thread_shards == dask_shards == 2
    assert thread_goals.keys() == dask_goals.keys() == {s.key for s in specs}
    assert all(np.array_equal(thread_goals[k], dask_goals[k]) for k in thread_goals)
    fields = ("key", "task", "setting", "seed", "success", "length")
    assert [{f: r[f] for f in fields} for r in thread_records] == [{f: r[f] for f in fields} for r in dask_records]
