"""Rollout videos on the real tabletop: base and GIFT side by side, the goal image in GIFT's corner."""

import imageio.v2 as imageio
import numpy as np
import torch

from gift_core.evaluate import eval_specs
from gift_core.policies import make_policy
from gift_core.sim.rollout import first_observation
from gift_core.video import BANNER, PANEL, compare
from policy_data import SMALL


def test_side_by_side_mp4_of_base_and_gift(tmp_path):
    torch.manual_seed(0)
    base = make_policy("mini-cogact", **{**SMALL, "state_dim": 7}).eval()
    gift = base.with_goal_injection().eval()
    spec = eval_specs("tabletop", ["pick"], ["visual_matching"], 1, 100_000)[0]
    goal = np.full_like(first_observation(spec)[0]["image"], 255)   # a white goal: easy to find in the corner
    path = tmp_path / "pick.mp4"
    outcome = compare({"base": base, "GIFT": gift}, spec, goal, path, max_steps=12)
    assert set(outcome) == {"base", "GIFT"}
    frames = imageio.mimread(path)
    assert len(frames) == 13 and frames[0].shape == (PANEL + BANNER, 2 * PANEL, 3)
    corner = frames[0][BANNER + 4:BANNER + PANEL // 4 - 4]   # top-right corner of each panel, inside the frame
    base_corner, gift_corner = (corner[:, right - PANEL // 4 + 4:right - 4] for right in (PANEL, 2 * PANEL))
    assert gift_corner.mean() > 240 and base_corner.mean() < 200   # the goal shows in GIFT's panel only
