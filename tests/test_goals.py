"""The content-addressed goal cache: key stability, hits and misses, atomic concurrent writes, goal sources."""

import json
import multiprocessing as mp
import subprocess
import sys
import time

import numpy as np
import pytest

from gift_core.editor.sources import SourceContext, blur_noise, build_source
from gift_core.goals import GoalCache, GoalRequest, cache_key, episode_requests, generate_goals, load_goals, save_goal_index
from gift_core.sim.base import EpisodeSpec
from gift_core.sim.rollout import run_expert
from editor_helpers import scene, tiny_params, write_many

IDENTITY = {"base": "sha256:abc", "lora": "def", "steps": 20, "alpha": 0.5, "inject_frac": 0.25}


def _episodes(n: int):
    specs = [EpisodeSpec("tabletop", "pick", "visual_matching", seed) for seed in range(n)]
    return [(s, scene(5 + 7 * i, 10, "red"), "pick up the red cube") for i, s in enumerate(specs)]


def test_cache_key_is_stable_and_hashes_every_field():
    obs = scene(10, 10, "red")
    key = cache_key(obs, "pick up the red cube", "ours", 42, IDENTITY)
    assert key == cache_key(obs.copy(), "pick up the red cube", "ours", 42, dict(reversed(IDENTITY.items())))
    code = ("import sys; sys.path.insert(0, 'tests'); from editor_helpers import scene; "
            "from gift_core.goals import cache_key; "
            f"print(cache_key(scene(10, 10, 'red'), 'pick up the red cube', 'ours', 42, {IDENTITY!r}))")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == key
    changed_obs = obs.copy()
    changed_obs[0, 0, 0] ^= 1
    variants = [cache_key(changed_obs, "pick up the red cube", "ours", 42, IDENTITY),
                cache_key(obs, "pick up the blue cube", "ours", 42, IDENTITY),
                cache_key(obs, "pick up the red cube", "turbo", 42, IDENTITY),
                cache_key(obs, "pick up the red cube", "ours", 22, IDENTITY)]
    variants += [cache_key(obs, "pick up the red cube", "ours", 42, {**IDENTITY, field: value})
                 for field, value in [("base", "sha256:abd"), ("lora", "deg"), ("steps", 4), ("alpha", 0.4),
                                      ("inject_frac", 0.3)]]
    assert len({key, *variants}) == 1 + len(variants)


def test_second_run_generates_nothing(tmp_path):
    source = build_source("degraded", SourceContext(editor=tiny_params()))
    episodes = _episodes(5)
    gt = [scene(60, 90, "red") for _ in episodes]
    index, stats = generate_goals(episodes, source, 42, tmp_path, progress=False, gt_goals=gt)
    assert stats == {"episodes": 5, "hits": 0, "generated": 5}
    again, stats = generate_goals(episodes, source, 42, tmp_path, progress=False, gt_goals=gt)
    assert again == index and stats == {"episodes": 5, "hits": 5, "generated": 0}
    _, stats = generate_goals(episodes, source, 22, tmp_path, progress=False, gt_goals=gt)
    assert stats["generated"] == 5  # another seed misses
    save_goal_index(index, tmp_path / "index" / "degraded-42.json")
    goals = load_goals(tmp_path / "index" / "degraded-42.json", tmp_path)
    assert list(goals) == [s.key for s, _, _ in episodes]
    first_key = index[episodes[0][0].key]
    np.testing.assert_array_equal(goals[episodes[0][0].key], blur_noise(gt[0], int(first_key[:8], 16)))
    meta = GoalCache(tmp_path).meta(first_key)
    assert meta["source"] == "degraded" and meta["seed"] == 42 and meta["spec"] == episodes[0][0].key
    assert not list(tmp_path.rglob("*.tmp"))


def test_concurrent_writers_never_corrupt_an_entry(tmp_path):
    keys = [cache_key(scene(i % 100, i // 100, "blue"), "x", "gt", 0, {}) for i in range(300)]
    start_at = time.time() + 4.0
    with mp.get_context("spawn").Pool(4) as pool:
        jobs = [(str(tmp_path), keys if w % 2 else keys[::-1], 10 * (w + 1), start_at) for w in range(4)]
        written = pool.map(write_many, jobs)
    assert sum(written) == len(keys)  # each entry written exactly once
    assert sum(1 for w in written if w) >= 2  # the writers did race (two ends of the key list)
    cache = GoalCache(tmp_path)
    for key in keys:
        image, meta = cache.get(key), cache.meta(key)  # get() checks the PNG against the sidecar's hash
        assert np.all(image == meta["writer"])
    assert not list(tmp_path.rglob("*.tmp"))


def test_corrupt_entry_and_bad_key_are_reported(tmp_path):
    cache = GoalCache(tmp_path)
    key = cache_key(scene(1, 1, "red"), "x", "gt", 0, {})
    cache.put(key, scene(2, 2, "red"), {})
    cache.paths(key)[0].write_bytes(b"not a png")
    with pytest.raises(ValueError, match="corrupt"):
        cache.get(key)
    with pytest.raises(ValueError, match="not a goal cache key"):
        cache.get("../etc")
    with pytest.raises(KeyError, match="no goal cached"):
        cache.get("0" * 64)
    with pytest.raises(FileNotFoundError, match="goal index missing"):
        load_goals(tmp_path / "none.json", tmp_path)


def test_unknown_source_names_the_registered_ones():
    with pytest.raises(ValueError, match="registered"):
        build_source("magic", SourceContext(editor=tiny_params()))
    with pytest.raises(ValueError, match="degraded mode"):
        build_source("degraded", SourceContext(editor=tiny_params(), degraded="smudge"))


@pytest.mark.slow
def test_gt_and_other_task_sources_on_the_tabletop_sim(tmp_path):
    spec = EpisodeSpec("tabletop", "pick", "visual_matching", 3)
    (episode,) = episode_requests([spec], 64, progress=False)
    assert episode[1].shape == (64, 64, 3) and episode[2]
    expert = run_expert(spec, 64)
    np.testing.assert_array_equal(episode[1], expert.first_image)
    index, _ = generate_goals([episode], build_source("gt", SourceContext(editor=tiny_params())), 42, tmp_path,
                              progress=False)
    save_goal_index(index, tmp_path / "gt.json")
    np.testing.assert_array_equal(load_goals(tmp_path / "gt.json", tmp_path)[spec.key], expert.goal_image)
    other = build_source("degraded", SourceContext(editor=tiny_params(), degraded="other_task"))
    (goal,) = other.generate([GoalRequest(spec, episode[1], episode[2], 7)])
    assert goal.shape == (64, 64, 3) and not np.array_equal(goal, expert.goal_image)
    assert json.loads((tmp_path / "gt.json").read_text()) == index
