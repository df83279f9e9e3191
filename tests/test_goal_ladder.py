"""bench/goal_ladder.py on Meta-World: the target it reads and where the anatomy rung says an episode ended."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from gift_core.sim.base import EpisodeSpec
from gift_core.sim.rollout import run_expert

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import goal_ladder  # noqa: E402


class Replay:
    """A policy that replays one expert episode's actions (the env is deterministic by seed)."""

    def __init__(self, episode):
        self.actions, self.step = episode.actions, 0

    def reset_episode(self, instruction, goal_image=None, seed=0):
        self.step = 0

    def act(self, obs):
        self.step += 1
        return self.actions[min(self.step - 1, len(self.actions) - 1)]


def test_family_names_its_benchmark():
    assert goal_ladder.benchmark_of("place_at_goal") == "tabletop"
    assert goal_ladder.benchmark_of("reach-v3") == "metaworld"
    with pytest.raises(ValueError, match="no-such-task"):
        goal_ladder.benchmark_of("no-such-task")


@pytest.mark.parametrize("benchmark, task", [("metaworld", "reach-v3"), ("metaworld", "push-v3"),
                                             ("metaworld_goal_hidden", "reach-v3")])
def test_the_expert_ends_at_the_target_the_ladder_reads(benchmark, task):
    episodes = [run_expert(EpisodeSpec(benchmark, task, "visual_matching", seed)) for seed in (11, 12)]
    own = goal_ladder.targets(benchmark, task, episodes)
    assert own.shape == (2, 3) and not np.allclose(own[0], own[1])   # a new target every seed
    found = goal_ladder.metaworld_anatomy(Replay(episodes[0]), benchmark, task, episodes[:1], None, own[:1], own[1:])
    (record,) = found["by_seed"].values()
    assert record["distance"] <= 0.05                                # Meta-World's success radius
    assert record["nearer_shown"] and found["nearer_shown"] == 1.0
    swapped = goal_ladder.metaworld_anatomy(Replay(episodes[0]), benchmark, task, episodes[:1], None, own[1:], own[:1])
    assert swapped["nearer_shown"] == 0.0                            # nearer its own target than the other


def success_record(outcomes) -> dict:
    return {"successes": int(sum(outcomes)), "trials": len(outcomes),
            "by_seed": {str(200_000 + i): bool(o) for i, o in enumerate(outcomes)}}


def test_pooled_runs_give_one_interval_whatever_their_order(tmp_path, capsys):
    """--pool: the runs are strata of a seeded bootstrap; the files' order must not change the interval (they
    are taken in the order of their training runs' --tune-seed)."""
    rng = np.random.default_rng(5)   # outcomes whose interval moved with the order (+34.0 or +33.3 low end)
    paths = []
    for run, (p_gift, p_twin) in enumerate([(0.6, 0.2), (0.3, 0.25), (0.8, 0.1)]):
        path = tmp_path / f"ladder-seed{run}.json"
        path.write_text(json.dumps({
            "args": {"tune_seed": str(run)},
            "gift": {"success": success_record(rng.random(48) < p_gift)},
            "baseline": {"success": success_record(rng.random(48) < p_twin)}}))
        paths.append(path)
    printed = []
    for order in (paths, paths[::-1], [paths[1], paths[2], paths[0]]):
        goal_ladder.pooled(order)
        printed.append(capsys.readouterr().out)
    assert printed[0] == printed[1] == printed[2]
    assert "per run [" in printed[0] and "gift - baseline" in printed[0]


def test_a_goal_information_rerun_keeps_the_success_recorded_before():
    """--no-success re-runs a rung for its goal information only: the success it recorded earlier stays."""
    earlier = {"goal_information": {"held_out": 1.2}, "success": success_record([1, 0, 1]),
               "success_shuffled_goal": success_record([0, 0, 1])}
    rerun = {"goal_information": {"held_out": 1.3}, "success": goal_ladder.success(None, "metaworld", "reach-v3", [], None, run=False),
             "success_shuffled_goal": goal_ladder.success(None, "metaworld", "reach-v3", [], None, run=False)}
    kept = goal_ladder.merged_rung(rerun, earlier)
    assert kept["goal_information"] == {"held_out": 1.3}
    assert kept["success"] == earlier["success"] and kept["success_shuffled_goal"] == earlier["success_shuffled_goal"]
    assert goal_ladder.merged_rung(rerun, None) == rerun                  # nothing earlier: the rerun as it is
    fresh = {"goal_information": {}, "success": success_record([0, 0, 0])}
    assert goal_ladder.merged_rung(fresh, earlier)["success"] == fresh["success"]   # a new rollout replaces it


@pytest.mark.slow
def test_the_ladder_runs_its_rungs_end_to_end_on_the_hidden_goal_benchmark(tmp_path, monkeypatch):
    """main() on a tiny recipe: demos, probe, base, GIFT and its no-goal twin, each with its success record."""
    monkeypatch.setattr(sys, "argv", [
        "goal_ladder.py", "--benchmark", "metaworld_goal_hidden", "--family", "reach-v3", "--train", "3",
        "--held-out", "2", "--trials", "2", "--epochs", "1", "--steps", "2", "--rungs", "probe,base,gift,baseline",
        "--out", str(tmp_path)])
    monkeypatch.chdir(Path(__file__).resolve().parents[1])   # params.yaml's seed offsets
    goal_ladder.main()
    (report_path,) = (tmp_path / "metaworld_goal_hidden-reach-v3-3-mini-cogact").glob("ladder-*.json")
    report = json.loads(report_path.read_text())
    assert set(report["probe_r2"]) == {"F_t", "F_g", "F_g - F_t"}
    for rung in ("base", "gift", "baseline"):
        assert report[rung]["success"]["trials"] == 2
        assert set(report[rung]["success"]["by_seed"]) == {"200000", "200001"}
    assert report["gift"]["success_shuffled_goal"]["trials"] == 2
    assert (tmp_path / "metaworld_goal_hidden-reach-v3-train-3.pkl").exists()
