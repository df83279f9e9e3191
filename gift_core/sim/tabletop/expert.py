"""Scripted experts: waypoint plans from privileged state, followed with a clipped proportional controller."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from gift_core.sim.tabletop import scene
from gift_core.sim.tabletop.env import FOOTPRINT, POS_SCALE, ROT_SCALE, TabletopEnv
from gift_core.sim.tabletop.scene import shape_of

OPEN, CLOSED = -1.0, 1.0
APPROACH = 0.08              # height above a grasp point to come down from
CARRY_Z = 0.14               # grip height while carrying
POS_GAIN, ROT_GAIN = 0.7, 0.7
NEAR_OFFSET = 0.07           # centre distance the move_near expert aims for


@dataclass
class Waypoint:
    """Go to `target()` (grip position, evaluated when the waypoint starts) with yaw `yaw`, gripper `grip`."""

    target: Callable[[], np.ndarray]
    grip: float
    yaw: float = 0.0
    tol: float = 0.012
    hold: int = 0            # extra steps to stay once reached (fingers closing or opening)


class WaypointExpert:
    """Follows waypoints in order; the action moves at most POS_SCALE per step, straight at the target."""

    def __init__(self, env: TabletopEnv, waypoints: list[Waypoint]):
        self.env, self.waypoints = env, waypoints
        self.index, self.held, self.goal = 0, 0, None

    def __call__(self, obs: dict) -> np.ndarray:
        env = self.env
        while self.index < len(self.waypoints):
            wp = self.waypoints[self.index]
            if self.goal is None:
                self.goal = np.asarray(wp.target(), dtype=np.float64)
            reached = (np.linalg.norm(self.goal - env.grip_pos()) < wp.tol
                       and abs(wp.yaw - env.hand_rpy()[2]) < 0.05)
            if not reached or self.held < wp.hold:
                self.held += reached
                break
            self.index, self.held, self.goal = self.index + 1, 0, None
        if self.index == len(self.waypoints):
            return np.array([0, 0, 0, 0, 0, 0, self.waypoints[-1].grip], dtype=np.float32)
        wp = self.waypoints[self.index]
        move = POS_GAIN * (self.goal - env.grip_pos()) / POS_SCALE
        move /= max(1.0, float(np.linalg.norm(move)))
        turn = np.clip(ROT_GAIN * (np.array([0.0, 0.0, wp.yaw]) - env.hand_rpy()) / ROT_SCALE, -1, 1)
        return np.concatenate([move, turn, [wp.grip]]).astype(np.float32)


# ---- plan pieces ----

def _at(point) -> Callable[[], np.ndarray]:
    return lambda: np.asarray(point, dtype=np.float64)


def _grasp_yaw(env: TabletopEnv, slot: str) -> float:
    """Cubes: their yaw folded into [-pi/4, pi/4); cans are round."""
    if shape_of(slot) != "cube":
        return 0.0
    return float((env.object_yaw(slot) + np.pi / 4) % (np.pi / 2) - np.pi / 4)


def grasp(env: TabletopEnv, slot: str) -> list[Waypoint]:
    yaw = _grasp_yaw(env, slot)
    centre = lambda: env.object_pos(slot)   # noqa: E731
    return [
        Waypoint(lambda: centre() + [0, 0, APPROACH], OPEN, yaw),
        Waypoint(centre, OPEN, yaw, tol=0.005),
        Waypoint(centre, CLOSED, yaw, tol=0.01, hold=3),
        Waypoint(lambda: np.r_[env.grip_pos()[:2], CARRY_Z], CLOSED, yaw, tol=0.02),
    ]


def place(env: TabletopEnv, slot: str, dest: Callable[[], np.ndarray], yaw: float) -> list[Waypoint]:
    """Carry the held object so its centre lands on `dest()`, let go, back off upwards."""
    def grip_for(point: np.ndarray) -> np.ndarray:
        return point + env.grip_pos() - env.object_pos(slot)   # the object's offset in the hand

    return [
        Waypoint(lambda: grip_for(np.r_[dest()[:2], CARRY_Z - 0.01]), CLOSED, yaw),
        Waypoint(lambda: grip_for(dest()), CLOSED, yaw, tol=0.005),
        Waypoint(lambda: env.grip_pos(), OPEN, yaw, tol=0.02, hold=2),
        Waypoint(lambda: env.grip_pos() + [0, 0, 0.06], OPEN, yaw),
    ]


def open_drawer(env: TabletopEnv, side: str) -> list[Waypoint]:
    gap = env.fixture_pos(f"drawer_{side}") + [0, scene.HANDLE_GAP_Y, 0]
    hook = np.r_[gap[:2], scene.HANDLE_Z - 0.005]
    return [
        Waypoint(_at(np.r_[gap[:2], 0.12]), CLOSED),
        Waypoint(_at(hook), CLOSED, tol=0.005),
        Waypoint(_at(hook - [0, scene.DRAWER_TRAVEL, 0]), CLOSED, tol=0.015),
        Waypoint(lambda: np.r_[env.grip_pos()[:2], 0.12], CLOSED),
    ]


def close_drawer(env: TabletopEnv, side: str) -> list[Waypoint]:
    bar = env.fixture_pos(f"drawer_{side}") + [0, scene.HANDLE_BAR_Y, 0]
    front = np.r_[bar[0], bar[1] - 0.03, scene.HANDLE_Z]
    shut = np.r_[bar[0], scene.DRAWER_Y + scene.HANDLE_BAR_Y - 0.01, scene.HANDLE_Z]
    return [
        Waypoint(_at(np.r_[front[:2], 0.12]), CLOSED),
        Waypoint(_at(front), CLOSED, tol=0.006),
        Waypoint(_at(shut), CLOSED, tol=0.006),
    ]


def _near_spot(env: TabletopEnv, slot: str, reference: str) -> np.ndarray:
    """A free spot NEAR_OFFSET from the reference, on the side the object comes from if possible."""
    ref, start = env.object_pos(reference), env.object_pos(slot)
    others = [s for s in env.family.layout.objects if s not in (slot, reference)]
    others += list(scene.DISTRACTORS) if env.variant else []   # parked ones lie far off the table
    base = np.arctan2(*(start - ref)[1::-1])
    for delta in np.linspace(0, np.pi, 7)[:, None] * [1, -1]:
        for angle in base + delta:
            spot = ref[:2] + NEAR_OFFSET * np.array([np.cos(angle), np.sin(angle)])
            free = all(np.linalg.norm(spot - env.object_pos(o)[:2]) > FOOTPRINT[shape_of(o)] + 0.045 for o in others)
            if free and np.all(np.abs(spot) < [0.28, 0.22]):
                return np.r_[spot, env.rest_height(slot) + 0.003]
    return np.r_[ref[:2] + [NEAR_OFFSET, 0], env.rest_height(slot) + 0.003]


def plan(env: TabletopEnv, pad: str | None = None) -> list[Waypoint]:
    """The waypoints of the current episode's task; place_at_goal: to `pad` instead of the target, if given."""
    task = env.task
    half = scene.OBJECT_HALF_HEIGHT[shape_of(task.target)] if task.target else 0.0
    if task.family == "drawer":
        return (open_drawer if task.direction == "open" else close_drawer)(env, task.reference)
    if task.family == "pick":
        return grasp(env, task.target)[:3] + [
            Waypoint(lambda: env.grip_pos() + [0, 0, 0.1], CLOSED, _grasp_yaw(env, task.target))]
    if task.family == "move_near":
        spot = _near_spot(env, task.target, task.reference)
        dest = _at(spot)
    elif task.family == "stack":
        ref = task.reference
        dest = lambda: env.object_pos(ref) + [0, 0, scene.OBJECT_HALF_HEIGHT[shape_of(ref)] + half + 0.004]  # noqa: E731
    elif task.family == "put_on":
        top = 2 * (scene.PLATE_HALF if task.reference == "plate" else scene.TOWEL_THICK)
        dest = _at(env.fixture_pos(task.reference) + [0, 0, top + half + 0.004])
    elif task.family == "place_at_goal":
        dest = _at(np.r_[env.fixture_pos(pad or task.reference)[:2], half + 0.004])
    elif task.family == "put_in_basket":
        dest = _at(env.fixture_pos("basket") + [0, 0, scene.BASKET_FLOOR + half + 0.01])
    elif task.family == "put_in_drawer":
        drawer = f"drawer_{task.reference}"
        exposed = lambda: (env.drawer_opening(task.reference) - 2 * scene.DRAWER_HALF_Y + 0.004) / 2  # noqa: E731
        dest = lambda: env.fixture_pos(drawer) + [0, exposed(), scene.DRAWER_FLOOR + half + 0.005]  # noqa: E731
        yaw = _grasp_yaw(env, task.target)
        return open_drawer(env, task.reference) + grasp(env, task.target) + place(env, task.target, dest, yaw)
    else:
        raise ValueError(f"no expert for task family {task.family!r}")
    yaw = _grasp_yaw(env, task.target)
    return grasp(env, task.target) + place(env, task.target, dest, yaw)


def make_expert(env: TabletopEnv, pad: str | None = None) -> WaypointExpert:
    """The scripted expert of the episode `env` was just reset to. place_at_goal: `pad` sends it to that
    candidate instead of the target (a goal-blind expert that guesses)."""
    if env.task is None:
        raise ValueError("reset the environment before asking for its expert")
    return WaypointExpert(env, plan(env, pad))
