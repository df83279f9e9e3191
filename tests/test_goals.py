"""The content-addressed goal cache: key stability, hits and misses, atomic concurrent writes, goal sources."""

import json
import multiprocessing as mp
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gift_core.editor.io import code_digest
from gift_core.editor.pipeline import LORA_WEIGHT_NAME
from gift_core.editor.sources import SourceContext, blur_noise, build_source, editor_identity, model_id
from gift_core.goals import (GoalCache, GoalRequest, cache_key, episode_requests, generate_goals, item_seed,
                             load_goals, save_goal_index, seconds_per_goal)
from gift_core.sim.base import EpisodeSpec
from gift_core.sim.rollout import expert_goal_images, run_expert
from editor_helpers import scene, tiny_params, write_many

ROOT = Path(__file__).resolve().parent.parent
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
    noise_seed = item_seed(episodes[0][1], episodes[0][2], "degraded", 42)
    np.testing.assert_array_equal(goals[episodes[0][0].key], blur_noise(gt[0], noise_seed))
    meta = GoalCache(tmp_path).meta(first_key)
    assert meta["source"] == "degraded" and meta["seed"] == 42 and meta["spec"] == episodes[0][0].key
    assert not list(tmp_path.rglob("*.tmp"))


@pytest.mark.slow   # several writer processes, ~5 s (make test-fast stays under 2 min)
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


def test_expert_goal_images_equal_each_expert_rollouts_last_frame():
    """Shared envs and frames drawn only at the end give run_expert's terminal frame, byte for byte."""
    specs = [EpisodeSpec("tabletop", "drawer", setting, seed) for setting in ("visual_matching", "variant_aggregation")
             for seed in (5, 6)] + [EpisodeSpec("metaworld", "reach-v3", "visual_matching", seed) for seed in (1, 2)]
    goals = expert_goal_images(specs, 48)
    for spec, goal in zip(specs, goals):
        np.testing.assert_array_equal(goal, run_expert(spec, 48).goal_image, err_msg=spec.key)
    assert not np.array_equal(goals[0], goals[1])


# Edits that change the goals but not the params (the issue measured up to 3, 6 and 24 grey levels for the
# first three), each as (file under gift_core/, text, replacement), and the digest that must notice them.
CODE_EDITS = {
    "prompt template": ("editor", "editor/prompt.py", "A side-by-side image", "A side by side image"),
    "token budget": ("editor", "editor/prompt.py", "FLUX_T5_MAX_LENGTH = 512", "FLUX_T5_MAX_LENGTH = 256"),
    "solver": ("editor", "editor/pipeline.py", "z + h * self.velocity(midpoint, sigma + 0.5 * h, *model_inputs)",
               "z + h * self.velocity(z, sigma, *model_inputs)"),
    "expert": ("sim", "sim/tabletop/expert.py", "import numpy as np", "import numpy as np  # changed"),
}


def _package_copy(tmp_path: Path, name: str = "checkout") -> Path:
    root = tmp_path / name
    shutil.copytree(ROOT / "gift_core", root / "gift_core", ignore=shutil.ignore_patterns("__pycache__"))
    return root


@pytest.mark.parametrize("edit", CODE_EDITS)
def test_a_code_change_turns_a_hit_into_a_miss(tmp_path, edit):
    part, file, old, new = CODE_EDITS[edit]
    obs = scene(10, 10, "red")
    root = _package_copy(tmp_path)
    identity = {**IDENTITY, "code": code_digest(part)}
    cache = GoalCache(tmp_path / "cache")
    key = cache_key(obs, "pick up the red cube", "ours", 42, identity)
    cache.put(key, obs, {})
    unchanged = {**IDENTITY, "code": code_digest(part, root=root / "gift_core")}
    assert cache_key(obs, "pick up the red cube", "ours", 42, unchanged) in cache   # same code: a hit
    edited = _package_copy(tmp_path, "edited")   # a fresh root: code_digest reads each tree once per process
    target = edited / "gift_core" / file
    assert old in target.read_text(), f"{file} no longer holds {old!r}"
    target.write_text(target.read_text().replace(old, new))
    changed = {**IDENTITY, "code": code_digest(part, root=edited / "gift_core")}
    assert cache_key(obs, "pick up the red cube", "ours", 42, changed) not in cache


def test_every_source_identity_holds_its_code_digest(tmp_path):
    base, lora = tmp_path / "base", tmp_path / "lora"
    base.mkdir(), lora.mkdir()
    (base / "model_index.json").write_text("{}")
    (lora / LORA_WEIGHT_NAME).write_bytes(b"weights")
    context = SourceContext(editor=tiny_params(), base=base, lora_dir=lora)
    assert editor_identity(context, 4)["code"] == code_digest("editor")
    assert editor_identity(context, 4)["libraries"]["diffusers"]
    assert build_source("gt", context).identity()["code"] == code_digest("sim")
    assert build_source("degraded", context).identity()["code"] == code_digest("sim", "editor/sources.py")


def test_hub_base_is_keyed_by_its_cached_revision(tmp_path):
    repo = tmp_path / "models--black-forest-labs--FLUX.1-Fill-dev"
    (repo / "refs").mkdir(parents=True)
    assert model_id("black-forest-labs/FLUX.1-Fill-dev", tmp_path) == "black-forest-labs/FLUX.1-Fill-dev@unresolved"
    ids = []
    for commit in ("a" * 40, "b" * 40):   # the hub's layout: refs/main names the snapshot folder
        (repo / "snapshots" / commit).mkdir(parents=True)
        (repo / "refs" / "main").write_text(commit)
        ids.append(model_id("black-forest-labs/FLUX.1-Fill-dev", tmp_path))
    assert ids == [f"black-forest-labs/FLUX.1-Fill-dev@{c}" for c in ("a" * 40, "b" * 40)]


GT_RUN = """
import json, sys
sys.path.insert(0, {tests!r})
from editor_helpers import scene, tiny_params
from gift_core.editor.sources import SourceContext, build_source
from gift_core.goals import generate_goals
from gift_core.sim.base import EpisodeSpec
episodes = [(EpisodeSpec("tabletop", "pick", "visual_matching", i), scene(5 + 7 * i, 10, "red"), "pick")
            for i in range(3)]
gt = [scene(60, 90, "red")] * 3
print(json.dumps(generate_goals(episodes, build_source("gt", SourceContext(editor=tiny_params())), 42, {cache!r},
                                progress=False, gt_goals=gt)[1]))
"""


def test_gt_goals_are_regenerated_after_a_sim_change(tmp_path):
    cache = str(tmp_path / "cache")
    episodes = [(EpisodeSpec("tabletop", "pick", "visual_matching", i), scene(5 + 7 * i, 10, "red"), "pick")
                for i in range(3)]
    gt = [scene(60, 90, "red")] * 3
    source = build_source("gt", SourceContext(editor=tiny_params()))
    assert generate_goals(episodes, source, 42, cache, progress=False, gt_goals=gt)[1]["generated"] == 3
    assert generate_goals(episodes, source, 42, cache, progress=False, gt_goals=gt)[1]["hits"] == 3
    root = _package_copy(tmp_path)
    _, file, old, new = CODE_EDITS["expert"]
    (root / "gift_core" / file).write_text((root / "gift_core" / file).read_text().replace(old, new))
    run = subprocess.run([sys.executable, "-c", GT_RUN.format(tests=str(ROOT / "tests"), cache=cache)],
                         cwd=root, env={**os.environ, "PYTHONPATH": str(root)}, capture_output=True, text=True,
                         check=True)
    assert json.loads(run.stdout.strip().splitlines()[-1])["generated"] == 3


def test_seconds_per_goal_is_stored_with_each_entry_and_read_back_on_hits(tmp_path):
    """The batch-1 latency lives in the sidecars, so an all-hits rerun reports what the generating run did."""
    source = build_source("degraded", SourceContext(editor=tiny_params()))
    episodes = _episodes(5)
    gt = [scene(60, 90, "red") for _ in episodes]
    index, stats = generate_goals(episodes, source, 42, tmp_path, progress=False, gt_goals=gt)
    stored = {GoalCache(tmp_path).meta(key)["seconds_per_goal"] for key in index.values()}
    assert len(stored) == 1 and 0 < stored.pop() < 5
    first = seconds_per_goal(index.values(), tmp_path)
    again, stats = generate_goals(episodes, source, 42, tmp_path, progress=False, gt_goals=gt)
    assert stats["hits"] == 5 and seconds_per_goal(again.values(), tmp_path) == first


def test_a_model_file_is_identified_by_its_tensors_not_its_header_order(tmp_path):
    """safetensors writes metadata in hash-map order: the same LoRA saved by two processes differs in bytes
    (seen in the kill test), which must not change the goal cache key."""
    import struct

    import torch
    from safetensors.torch import save_file

    from gift_core.editor.io import file_sha256

    save_file({"a": torch.arange(6.0).reshape(2, 3)}, tmp_path / "saved.safetensors", metadata={"format": "pt"})
    raw = (tmp_path / "saved.safetensors").read_bytes()
    size = struct.unpack("<Q", raw[:8])[0]
    tensors = {k: v for k, v in json.loads(raw[8:8 + size]).items() if k != "__metadata__"}

    def with_metadata(name: str, metadata: dict, data: bytes) -> Path:
        header = json.dumps({"__metadata__": metadata, **tensors}, separators=(",", ":")).encode()
        header += b" " * (-len(header) % 8)
        (tmp_path / name).write_bytes(struct.pack("<Q", len(header)) + header + data)
        return tmp_path / name

    data = raw[8 + size:]
    one = with_metadata("one.safetensors", {"format": "pt", "x": "1"}, data)
    two = with_metadata("two.safetensors", {"x": "1", "format": "pt"}, data)
    other = with_metadata("other.safetensors", {"format": "pt", "x": "1"}, data[:-4] + b"\0\0\0\0")
    assert one.read_bytes() != two.read_bytes()
    assert file_sha256(one) == file_sha256(two)
    assert file_sha256(other) != file_sha256(one)
    (tmp_path / "not-really.safetensors").write_bytes(b"\xff" * 16)   # not a safetensors file: its bytes
    assert file_sha256(tmp_path / "not-really.safetensors") != file_sha256(one)


# ---- ours_filtered: the best of K candidates by a scorer trained on training triples ----

@pytest.mark.slow   # MobileNetV2 and MiniLM on 16 frames, a 150-step scorer fit: ~15 s CPU
def test_the_filter_keeps_the_candidate_the_scorer_prefers(tmp_path):
    from editor_helpers import synthetic_triples

    from gift_core.editor.filter import (best_candidates, candidate_seeds, load_scorer, save_scorer, score_candidates,
                                         train_scorer)

    triples = synthetic_triples(12, seed=0)
    trained, metrics = train_scorer(triples.first, triples.last, triples.instructions, triples.tasks, hidden=16,
                                    steps=150, lr=3e-3)
    assert metrics["ranks_real_over_unedited"] == 1.0, metrics
    save_scorer(trained, tmp_path / "scorer")
    scorer, _ = load_scorer(tmp_path / "scorer")          # as the source loads it
    held_out = synthetic_triples(4, seed=1)          # not trained on
    unedited_first = np.stack([held_out.first, held_out.last], axis=1)   # candidate 0: the first frame itself
    scores = score_candidates(scorer, held_out.first, unedited_first, held_out.instructions)
    assert (scores[:, 1] > scores[:, 0]).all(), scores
    chosen = best_candidates(unedited_first, scores)
    assert all(np.array_equal(c, last) for c, last in zip(chosen, held_out.last))   # not candidate 0
    flipped = best_candidates(unedited_first[:, ::-1], scores[:, ::-1])
    assert all(np.array_equal(c, last) for c, last in zip(flipped, held_out.last))
    seeds = candidate_seeds(12345, 4)
    assert len(set(seeds)) == 4 and seeds == candidate_seeds(12345, 4) and seeds != candidate_seeds(12346, 4)


def test_ours_filtered_is_keyed_by_k_and_the_scorer_digest(tmp_path):
    import torch

    from gift_core.editor.filter import GoalScorer, load_scorer, save_scorer
    from gift_core.editor.sources import filtered_identity

    def digest_of(seed: int, folder: str) -> str:
        torch.manual_seed(seed)
        save_scorer(GoalScorer(image_dim=6, text_dim=4, hidden=3), tmp_path / folder)
        return load_scorer(tmp_path / folder)[1]

    digest, same, other = digest_of(0, "a"), digest_of(0, "b"), digest_of(1, "c")
    assert digest == same != other
    observation = np.zeros((8, 8, 3), np.uint8)
    key = lambda k, d: cache_key(observation, "pick", "ours_filtered", 42, filtered_identity(IDENTITY, k, d))  # noqa: E731
    assert key(4, digest) == key(4, same)
    assert len({key(4, digest), key(8, digest), key(4, other), cache_key(observation, "pick", "ours", 42, IDENTITY)}) == 4


def test_filter_candidates_are_validated():
    from gift_core.config import GoalFilterParams

    with pytest.raises(ValueError, match="candidates"):
        GoalFilterParams(candidates=1)
    with pytest.raises(ValueError, match="candidate"):
        GoalFilterParams(candidate=4)


class _CodeChanged:
    """A built source whose identity carries another code digest, as after an unrelated edit under gift_core/sim."""

    def __init__(self, source):
        self.source, self.name, self.batch_size = source, source.name, source.batch_size

    def identity(self) -> dict:
        return {**self.source.identity(), "code": "sha256:another-commit"}

    def generate(self, requests):
        return self.source.generate(requests)


def test_a_code_change_regenerates_a_goal_with_the_same_noise_draw(tmp_path):
    """The code digest keys the cache but not the noise: a change elsewhere in gift_core/sim must not re-draw
    the degraded (or editor) goals, or comparisons across commits mix code changes with noise draws."""
    source = build_source("degraded", SourceContext(editor=tiny_params()))
    episodes, gt = _episodes(4), [scene(60, 90, "red") for _ in range(4)]
    before, _ = generate_goals(episodes, source, 42, tmp_path / "a", progress=False, gt_goals=gt)
    after, stats = generate_goals(episodes, _CodeChanged(source), 42, tmp_path / "b", progress=False, gt_goals=gt)
    assert stats["generated"] == 4 and set(before.values()).isdisjoint(after.values())   # new keys: regenerated
    for spec_key in before:
        np.testing.assert_array_equal(GoalCache(tmp_path / "a").get(before[spec_key]),
                                      GoalCache(tmp_path / "b").get(after[spec_key]))
    other_seed, _ = generate_goals(episodes, source, 7, tmp_path / "c", progress=False, gt_goals=gt)
    assert not np.array_equal(GoalCache(tmp_path / "a").get(before[episodes[0][0].key]),
                              GoalCache(tmp_path / "c").get(other_seed[episodes[0][0].key]))


def test_evaluating_seeds_without_their_goals_names_the_command(tmp_path, monkeypatch):
    from gift_core import paths
    from tasks.evaluate import goal_index

    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"run `gift run-stage goals --source gt --seed 42 --seeds validation`"):
        goal_index("gt", 42, "validation")
    with pytest.raises(FileNotFoundError, match=r"run `gift run-stage goals --source ours --seed 22` first"):
        goal_index("ours", 22, "evaluation")
    save_goal_index({}, paths.goal_index_path("gt", 42, "validation"))
    assert goal_index("gt", 42, "validation") == Path("goals/index/gt-42-validation.json")
    assert paths.goal_set_cache("gt", 42, "validation") == Path("goals/cache/gt-42-validation")
    assert paths.goal_index_path("gt", 42) == Path("goals/index/gt-42.json")   # the DVC stage's, unchanged
