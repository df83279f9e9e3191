"""The task families: scene layout, instruction templates, episode sampling and success.

Seven are instruction-complete (the instruction names the target). place_at_goal is goal-specified, the
positive control of goal conditioning (as CALVIN's and OGBench's goal-conditioned tasks): the scene holds one
cube and CANDIDATES identical pads, the instruction names the cube but not the pad, and only the goal image
(the cube resting on one pad) says which. A policy that ignores its goal can do no better than 1 / CANDIDATES.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np

from gift_core.sim.tabletop import scene
from gift_core.sim.tabletop.scene import SceneLayout, shape_of

if TYPE_CHECKING:
    from gift_core.sim.tabletop.env import TabletopEnv

# What each scene holds, as SIMPLER's tasks: pick has one object, move_near and stack two (the
# instruction says which one moves), the paper-profile families three. Variant aggregation adds distractors.
ONE = ("cube0",)
CUBE_AND_CAN = ("cube0", "can0")
TWO_CUBES = ("cube0", "cube1")
THREE = ("cube0", "cube1", "can0")
CANDIDATES = 3               # place_at_goal's pads


@dataclass(frozen=True)
class Family:
    name: str
    layout: SceneLayout
    templates: tuple[str, ...]


FAMILIES: dict[str, Family] = {f.name: f for f in [
    Family("pick", SceneLayout(ONE),
           ("pick up the {x}", "grasp the {x} and lift it", "lift the {x} off the table")),
    Family("move_near", SceneLayout(CUBE_AND_CAN),
           ("move the {x} near the {y}", "place the {x} next to the {y}", "put the {x} close to the {y}")),
    Family("drawer", SceneLayout(CUBE_AND_CAN, cabinet=True),
           ("{verb} the {side} drawer", "{verb} the {side} drawer of the cabinet")),
    Family("put_in_drawer", SceneLayout(THREE, cabinet=True),
           ("open the {side} drawer and put the {x} in it", "open the {side} drawer and place the {x} inside")),
    Family("stack", SceneLayout(TWO_CUBES),
           ("stack the {x} on the {y}", "put the {x} on top of the {y}", "place the {x} onto the {y}")),
    Family("put_on", SceneLayout(THREE, plate=True, towel=True),
           ("put the {x} on the {y}", "place the {x} onto the {y}", "move the {x} onto the {y}")),
    Family("put_in_basket", SceneLayout(THREE, basket=True),
           ("put the {x} in the basket", "drop the {x} into the basket", "place the {x} inside the basket")),
    Family("place_at_goal", SceneLayout(ONE, markers=CANDIDATES),
           ("put the {x} where the goal image shows it", "move the {x} to the pad of the goal image",
            "place the {x} on the pad it rests on in the goal")),
]}

# Families whose target only the goal image names. Goal sources that edit from the instruction alone (ours,
# turbo, susie) cannot know it: their goal-source table holds gt and degraded only.
GOAL_SPECIFIED = ("place_at_goal",)
INSTRUCTION_ONLY_SOURCES = ("ours", "turbo", "susie")


def goal_sources_for(family: str, sources: list[str]) -> list[str]:
    """The goal sources that can know `family`'s target: all for an instruction-complete family."""
    if family in GOAL_SPECIFIED:
        return [s for s in sources if s not in INSTRUCTION_ONLY_SOURCES]
    return list(sources)


@dataclass
class TaskInstance:
    """One episode's task: what the instruction refers to, in terms of scene slots."""

    family: str
    instruction: str
    target: str = ""                     # slot of the object to move ("" for drawer)
    reference: str = ""                  # slot / fixture it goes to or near, or the drawer side
    direction: str = ""                  # drawer: "open" or "close"
    names: dict[str, str] = field(default_factory=dict)   # slot -> "red cube"


def sample_colors(layout: SceneLayout, rng: np.random.Generator) -> dict[str, str]:
    """A distinct colour per object, so "the red cube" names exactly one object by colour alone."""
    colors = list(scene.COLORS)
    if len(layout.objects) > len(colors):
        raise ValueError(f"{len(layout.objects)} objects but only {len(colors)} colours")
    return {slot: colors[i] for slot, i in zip(layout.objects, rng.permutation(len(colors)))}


def sample_task(family: Family, colors: dict[str, str], rng: np.random.Generator) -> TaskInstance:
    names = {slot: f"{colors[slot]} {shape_of(slot)}" for slot in family.layout.objects}
    template = family.templates[rng.integers(len(family.templates))]
    slots = list(family.layout.objects)
    order = rng.permutation(len(slots))
    x, y = slots[order[0]], slots[order[-1]]      # y (the reference) is only read when the scene has two
    task = TaskInstance(family.name, "", target=x, names=names)
    if family.name == "place_at_goal":
        task.reference = family.layout.marker_names[rng.integers(len(family.layout.marker_names))]
        task.instruction = template.format(x=names[x])
    elif family.name in ("move_near", "stack"):
        task.reference = y
        task.instruction = template.format(x=names[x], y=names[y])
    elif family.name == "put_on":
        task.reference = ("plate", "towel")[rng.integers(2)]
        task.instruction = template.format(x=names[x], y=task.reference)
    elif family.name in ("drawer", "put_in_drawer"):
        task.reference = ("left", "right")[rng.integers(2)]
        task.direction = "open" if family.name == "put_in_drawer" else ("open", "close")[rng.integers(2)]
        if family.name == "drawer":
            task.target = ""
        task.instruction = template.format(x=names[x], side=task.reference, verb=task.direction)
    else:
        task.instruction = template.format(x=names[x])
    return task


def well_posed(task: TaskInstance, positions: dict[str, np.ndarray]) -> bool:
    """False for layouts where the task starts (nearly) done: move_near's objects already close."""
    if task.family == "move_near":
        return np.linalg.norm(positions[task.target] - positions[task.reference]) > NEAR_DISTANCE + 0.06
    return True


# ---- success, from simulator state ----

LIFT_HEIGHT = 0.05
NEAR_DISTANCE = 0.1
DRAWER_OPEN, DRAWER_CLOSED = 0.09, 0.01


def _placed(env: TabletopEnv, slot: str) -> bool:
    """Let go of and at rest."""
    return env.finger_contacts(slot) == 0 and env.object_speed(slot) < 0.05


def _pick(env: TabletopEnv, task: TaskInstance) -> bool:
    lifted = env.object_pos(task.target)[2] - env.rest_height(task.target) > LIFT_HEIGHT
    return lifted and env.finger_contacts(task.target) == 2


def _move_near(env: TabletopEnv, task: TaskInstance) -> bool:
    x, y = env.object_pos(task.target), env.object_pos(task.reference)
    on_table = abs(x[2] - env.rest_height(task.target)) < 0.01
    return np.linalg.norm(x[:2] - y[:2]) < NEAR_DISTANCE and on_table and _placed(env, task.target)


def _stack(env: TabletopEnv, task: TaskInstance) -> bool:
    x, y = env.object_pos(task.target), env.object_pos(task.reference)
    heights = scene.OBJECT_HALF_HEIGHT[shape_of(task.target)] + scene.OBJECT_HALF_HEIGHT[shape_of(task.reference)]
    on_top = np.linalg.norm(x[:2] - y[:2]) < 0.025 and x[2] - y[2] > heights - 0.01
    return on_top and _placed(env, task.target) and env.object_speed(task.reference) < 0.05


def _put_on(env: TabletopEnv, task: TaskInstance) -> bool:
    x, fixture = env.object_pos(task.target), env.fixture_pos(task.reference)
    offset = np.abs(x[:2] - fixture[:2])
    if task.reference == "plate":
        inside = np.linalg.norm(offset) < scene.PLATE_RADIUS - 0.01
    else:
        inside = bool(np.all(offset < scene.TOWEL_HALF - 0.01))
    low = x[2] < env.rest_height(task.target) + 0.015
    return inside and low and _placed(env, task.target)


def _place_at_goal(env: TabletopEnv, task: TaskInstance) -> bool:
    x, pad = env.object_pos(task.target), env.fixture_pos(task.reference)
    on_pad = np.linalg.norm(x[:2] - pad[:2]) < scene.MARKER_RADIUS
    return on_pad and abs(x[2] - env.rest_height(task.target)) < 0.01 and _placed(env, task.target)


def goal_positions(env: TabletopEnv) -> dict[str, np.ndarray]:
    """Where the current task wants each object it moves (xy, world frame), where one place says it: the pad
    (place_at_goal), the plate or towel (put_on), the other cube (stack), the basket; {} otherwise. With
    TaskInstance.names (slot -> "red cube") and scene.COLORS this locates each object in the goal image."""
    task = env.task
    if task.family in ("place_at_goal", "put_on"):
        return {task.target: env.fixture_pos(task.reference)[:2]}
    if task.family == "stack":
        return {task.target: env.object_pos(task.reference)[:2]}
    if task.family == "put_in_basket":
        return {task.target: env.fixture_pos("basket")[:2]}
    return {}


def _put_in_basket(env: TabletopEnv, task: TaskInstance) -> bool:
    x, basket = env.object_pos(task.target), env.fixture_pos("basket")
    inside = bool(np.all(np.abs(x[:2] - basket[:2]) < scene.BASKET_HALF - scene.BASKET_WALL))
    return inside and x[2] < scene.BASKET_HEIGHT and _placed(env, task.target)


def _drawer(env: TabletopEnv, task: TaskInstance) -> bool:
    opening = env.drawer_opening(task.reference)
    return opening > DRAWER_OPEN if task.direction == "open" else opening < DRAWER_CLOSED


def _put_in_drawer(env: TabletopEnv, task: TaskInstance) -> bool:
    local = env.object_pos(task.target) - env.fixture_pos(f"drawer_{task.reference}")
    inside = (abs(local[0]) < scene.DRAWER_HALF_X - 0.008 and abs(local[1]) < scene.DRAWER_HALF_Y - 0.008
              and local[2] < scene.DRAWER_WALL_TOP)
    return env.drawer_opening(task.reference) > DRAWER_OPEN - 0.01 and inside and _placed(env, task.target)


SUCCESS: dict[str, Callable[[TabletopEnv, TaskInstance], bool]] = {
    "pick": _pick, "move_near": _move_near, "drawer": _drawer, "put_in_drawer": _put_in_drawer,
    "stack": _stack, "put_on": _put_on, "put_in_basket": _put_in_basket, "place_at_goal": _place_at_goal,
}
