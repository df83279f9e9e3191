"""Rollout videos on the real tabletop, read back from the MP4: the instruction and step counter across the
top, the outcome marked at the step each episode ends, and the goal large under the policy that reads it."""

import imageio.v2 as imageio
import numpy as np
import torch

from gift_core.evaluate import eval_specs
from gift_core.policies import make_policy
from gift_core.sim.rollout import first_observation, run_expert
from gift_core.video import BORDER, HEADER, LABEL, PANEL, Recording, record, side_by_side, write_mp4
from policy_data import SMALL

SPEC = eval_specs("tabletop", ["pick"], ["visual_matching"], 1, 100_000)[0]


def tiny_policies():
    torch.manual_seed(0)
    base = make_policy("mini-cogact", **{**SMALL, "state_dim": 7}).eval()
    return base, base.with_goal_injection().eval()


def border(frame: np.ndarray, column: int) -> np.ndarray:
    """The mean colour of the outcome border's top edge over one column's camera (inside the border)."""
    top = HEADER + LABEL + 1
    return frame[top:top + BORDER - 2, column * PANEL + 16:(column + 1) * PANEL - 16].reshape(-1, 3).mean(0)


def test_outcome_marked_at_the_step_each_episode_ends(tmp_path):
    expert = run_expert(SPEC)   # the scripted expert: a real success
    assert expert.success
    success = Recording(list(expert.images), expert.success, expert.instruction)
    base, _ = tiny_policies()
    failure = record(base, SPEC, max_steps=8)   # an untrained policy, cut at 8 steps: a failure
    assert not failure.success and failure.instruction == success.instruction
    frames = imageio.mimread(write_mp4(side_by_side({"expert": success, "base": failure}), tmp_path / "v.mp4"),
                             memtest=False)
    assert len(frames) == success.steps + 1 > 9 and frames[0].shape == (HEADER + LABEL + PANEL, 2 * PANEL, 3)
    red, green = (np.array(c, dtype=float) for c in ((220, 40, 40), (40, 200, 70)))
    near = lambda colour, target: np.abs(colour - target).max() < 40   # noqa: E731 (H.264 is lossy)
    assert not near(border(frames[7], 1), red) and near(border(frames[8], 1), red)   # the failure, at its limit
    assert not near(border(frames[8], 0), green) and near(border(frames[-1], 0), green)   # the success, at its step
    assert near(border(frames[-1], 1), red)   # a finished episode keeps its mark
    counter = (slice(0, HEADER), slice(2 * PANEL - 120, 2 * PANEL))   # "step t / T", top right
    instruction = (slice(0, HEADER), slice(0, 200))
    assert np.abs(frames[1][counter].astype(int) - frames[2][counter]).mean() > 1
    assert np.abs(frames[1][instruction].astype(int) - frames[2][instruction]).mean() < 1
    assert frames[1][instruction].std() > 20   # text on the dark strip


def test_goal_shown_at_camera_size_under_the_policy_that_reads_it(tmp_path):
    base, gift = tiny_policies()
    goal = np.full_like(first_observation(SPEC)[0]["image"], 255)   # white: easy to find
    recordings = {"base": record(base, SPEC, max_steps=4),
                  "GIFT": record(gift, SPEC, goal, max_steps=4, goal_source="gt")}
    frames = imageio.mimread(write_mp4(side_by_side(recordings), tmp_path / "v.mp4"))
    assert len(frames) == 5 and frames[0].shape == (HEADER + 2 * (LABEL + PANEL), 2 * PANEL, 3)
    goal_row = frames[0][HEADER + 2 * LABEL + PANEL + 8:-8]
    assert goal_row[:, PANEL + 8:-8].mean() > 240 and goal_row[:, 8:PANEL - 8].mean() < 30
