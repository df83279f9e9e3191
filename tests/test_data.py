"""The dataset round trip through real lerobot and real MuJoCo, the split, and the bad-input errors."""

import json
from pathlib import Path

import numpy as np
import pytest

from gift_core.data.dataset import DatasetError, load_episodes, write_dataset
from gift_core.data.episodes import Episode
from gift_core.data.record import MAX_ATTEMPTS_FACTOR, demo_counts, record_demos
from gift_core.data.split import read_manifest, split_episodes, write_split
from gift_core.editor.data import load_triples
from gift_core.sim.registry import get_benchmark


@pytest.fixture(scope="module")
def demos():
    return list(record_demos("tabletop", ["pick", "drawer"], setting="visual_matching", episodes_per_task=2,
                             image_size=64, seed=0))


def test_dataset_round_trip(demos, tmp_path):
    root = tmp_path / "tabletop"
    count = write_dataset(demos, root, repo_id="gift/tabletop", image_size=64,
                          state_dim=get_benchmark("tabletop").state_dim)
    assert count == len(demos) and not root.with_name("tabletop.partial").exists()
    back = load_episodes(root)
    assert len(back) == len(demos)
    for written, read in zip(demos, back):
        np.testing.assert_array_equal(written.images, read.images)
        np.testing.assert_array_equal(written.actions, read.actions)
        np.testing.assert_array_equal(written.states, read.states)
        assert (written.instruction, written.task, written.seed) == (read.instruction, read.task, read.seed)
    # without images (what the training stages read): the same numbers, no frames decoded
    for written, read in zip([demos[1], demos[0]], load_episodes(root, [1, 0], images=False)):
        assert read.images.size == 0 and len(read) == len(written)
        np.testing.assert_array_equal(written.actions, read.actions)
        np.testing.assert_array_equal(written.states, read.states)
        assert (written.instruction, written.seed) == (read.instruction, read.seed)


def test_demos_end_on_success_frame(demos):
    assert all(e.success for e in demos)
    assert {e.task for e in demos} == {"pick", "drawer"}


def test_demos_split_over_looks_without_sharing_a_scene():
    assert demo_counts({"visual_matching": 0.5, "variant_aggregation": 0.5}, 5) == {
        "visual_matching": 3, "variant_aggregation": 2}
    assert demo_counts({"visual_matching": 1.0}, 4) == {"visual_matching": 4}
    shares = {"visual_matching": 0.5, "variant_aggregation": 0.5}
    mixed = list(record_demos("tabletop", ["pick"], setting=shares, episodes_per_task=2, image_size=64, seed=0))
    varied = next(record_demos("tabletop", ["pick"], setting="variant_aggregation", episodes_per_task=1,
                               image_size=64, seed=MAX_ATTEMPTS_FACTOR * 2))
    assert [e.seed for e in mixed] == [0, varied.seed]     # the second look's seeds start past the first's
    np.testing.assert_array_equal(mixed[1].images, varied.images)
    assert not np.array_equal(mixed[0].images[0], mixed[1].images[0])


def test_unknown_task_family_lists_valid_ones(tmp_path):
    with pytest.raises(ValueError, match=r"unknown task famil.*'fly'.*valid: \[.*'pick'"):
        next(record_demos("tabletop", ["pick", "fly"], setting="visual_matching", episodes_per_task=1,
                          image_size=64, seed=0))


def test_missing_dataset_names_the_file(tmp_path):
    with pytest.raises(DatasetError, match=r"info\.json does not exist"):
        load_episodes(tmp_path / "nothing")


def _synthetic(tasks, length=3, size=16):
    rng = np.random.default_rng(0)
    return [Episode(images=rng.integers(0, 255, (length, size, size, 3), dtype=np.uint8),
                    states=np.zeros((length, 4), np.float32), actions=np.zeros((length, 7), np.float32),
                    instruction=f"do {t}", task=t, success=True, seed=i) for i, t in enumerate(tasks)]


def test_corrupt_dataset_names_the_file(tmp_path):
    root = tmp_path / "ds"
    write_dataset(_synthetic(["a", "a"]), root, repo_id="gift/ds", image_size=16, state_dim=4)
    parquet = sorted((root / "data").rglob("*.parquet"))[0]
    parquet.write_bytes(b"not a parquet file")
    with pytest.raises(DatasetError, match=str(parquet.name)):
        load_episodes(root)


def test_split_is_deterministic_disjoint_and_stratified():
    tasks = ["pick"] * 20 + ["stack"] * 10
    first, again = split_episodes(tasks, 0.9, seed=3), split_episodes(tasks, 0.9, seed=3)
    assert first == again
    assert not set(first["train"]) & set(first["eval"])
    assert sorted(first["train"] + first["eval"]) == list(range(30))
    assert [tasks[i] for i in first["eval"]].count("pick") == 2
    assert [tasks[i] for i in first["eval"]].count("stack") == 1
    assert split_episodes(tasks, 0.9, seed=4) != first


def test_split_holds_out_a_fixed_number_per_task():
    tasks = ["pick"] * 40 + ["stack"] * 40
    parts = split_episodes(tasks, 0.9, seed=0, held_out_per_task=10)
    assert [tasks[i] for i in parts["eval"]].count("pick") == [tasks[i] for i in parts["eval"]].count("stack") == 10
    assert len(parts["train"]) == 60
    with pytest.raises(ValueError, match="leaves none to train on"):
        split_episodes(tasks, 0.9, seed=0, held_out_per_task=40)


def test_split_writes_triples(tmp_path):
    episodes = _synthetic(["pick"] * 4 + ["stack"] * 3)
    manifest = write_split(episodes, list(range(7)), tmp_path / "split", dataset="x", train_fraction=0.7, seed=0)
    assert read_manifest(tmp_path / "split") == manifest
    triples = load_triples(tmp_path / "split", "eval")
    assert triples.episode_indices == manifest["eval"]
    for i, index in enumerate(triples.episode_indices):
        episode = episodes[index]
        np.testing.assert_array_equal(triples.first[i], episode.first_image)
        np.testing.assert_array_equal(triples.last[i], episode.goal_image)
        assert (triples.instructions[i], triples.seeds[i]) == (episode.instruction, episode.seed)


def test_split_rejects_family_with_one_episode():
    with pytest.raises(ValueError, match="'solo' has 1 episode"):
        split_episodes(["pick", "pick", "solo"], 0.9, seed=0)
