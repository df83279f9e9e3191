"""The project's own MuJoCo tabletop benchmark: seven SIMPLER / LIBERO-like task families and a
goal-specified one (place_at_goal: the goal image, not the instruction, says which pad; tasks.py).

Scene: a table (top at z = 0) seen by a fixed oblique third-person camera ("front", from the
front and above) and, optionally, a wrist camera. A parallel gripper (a free body welded to a
mocap target, two slide fingers opening 9 cm) works over a 0.45 x 0.45 m area holding 4 cm cubes
and 6 cm cans in red / green / blue / yellow (one colour per object), a plate, a towel, a basket
and a two-drawer cabinet; each family's scene holds only what it needs. Objects and fixtures stand
on a jittered grid of slots (6 on the open table, 3 before the cabinet), as SIMPLER's episodes
draw from a few layouts. Simple geoms only (boxes, cylinders, capsules, planes),
one light without shadows, no multisampling, no reflections: a rendered step costs a few ms.

Families: pick, move_near, drawer (open or close, left or right), put_in_drawer, stack,
put_on (plate or towel), put_in_basket. Instructions name objects by colour and shape. As in
SIMPLER, a scene holds the objects its task is about: pick one, move_near and stack two (the
instruction says which one moves), drawer two bystanders, the other families three. Success is
read from the simulator state, and ends the episode (terminated); `max_episode_steps` = 120
truncates.

Action (7,), in [-1, 1], at 10 Hz: (dx, dy, dz) x 0.02 m, (droll, dpitch, dyaw) x 0.1 rad
applied to the gripper target each step (roll / pitch within +-0.35 rad, yaw within +-pi/2),
and the gripper: -1 open, +1 closed. State (7,): grip-point xyz (m), hand roll / pitch / yaw
(rad), finger opening (m).

Settings: `visual_matching` keeps one canonical look; `variant_aggregation` draws, per episode
and from the seed, the lighting, the table and wall texture and colour, 0-2 distractor objects
(balls, bottles in other colours) and a small camera-pose jitter. Same seed, same bytes.
"""

from __future__ import annotations

from gift_core.sim.base import ExpertPolicy
from gift_core.sim.tabletop.env import MAX_EPISODE_STEPS, STATE_DIM, TabletopEnv
from gift_core.sim.tabletop.expert import make_expert
from gift_core.sim.tabletop.tasks import FAMILIES

__all__ = ["TabletopBenchmark", "TabletopEnv"]


class TabletopBenchmark:
    name = "tabletop"
    state_dim = STATE_DIM
    max_episode_steps = MAX_EPISODE_STEPS

    def task_names(self) -> list[str]:
        return list(FAMILIES)

    def make_env(self, task: str, setting: str = "visual_matching", image_size: int = 128,
                 wrist_camera: bool = False) -> TabletopEnv:
        return TabletopEnv(task, setting=setting, image_size=image_size, wrist_camera=wrist_camera)

    def expert(self, env) -> ExpertPolicy:
        return make_expert(env.unwrapped)
