"""bench/goal_ladder.py on Meta-World: the target it reads and where the anatomy rung says an episode ended."""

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
