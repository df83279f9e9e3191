"""The MJCF of the tabletop scene, built per (family, setting) from simple geoms only.

World frame: the table top is z = 0, x points right and y away from the front camera.
The gripper is a gravity-compensated free body welded to a mocap body, with two slide fingers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Gripper geometry (metres). The grip site is the hand origin, between the fingers.
FINGER_OPEN = 0.045          # per-finger travel: inner gap is 2 * q (9 cm around a 4 cm cube)
FINGER_HALF = (0.006, 0.012, 0.037)
FINGERTIP_BELOW_GRIP = 0.015

# Graspable objects.
CUBE_HALF = 0.02
CAN_RADIUS, CAN_HALF = 0.02, 0.03
OBJECT_HALF_HEIGHT = {"cube": CUBE_HALF, "can": CAN_HALF, "ball": 0.022, "bottle": 0.035}

# Fixtures.
PLATE_RADIUS, PLATE_HALF = 0.06, 0.004
TOWEL_HALF, TOWEL_THICK = 0.065, 0.003
BASKET_HALF, BASKET_WALL, BASKET_HEIGHT = 0.075, 0.005, 0.06
BASKET_FLOOR = 0.006         # top of the basket floor
# Candidate places of the goal-specified family: flat identical pads on the table, no collisions.
MARKER_RADIUS, MARKER_HALF = 0.035, 0.001
MARKER_RGBA = (0.95, 0.95, 0.92, 1.0)

# Cabinet with two side-by-side drawers that slide towards the camera (-y).
CABINET_Y, CABINET_HALF_Y, CABINET_HALF_X = 0.18, 0.08, 0.18
CABINET_TOP = 0.08           # top surface height
DRAWER_X = {"left": -0.0875, "right": 0.0875}
DRAWER_HALF_X, DRAWER_HALF_Y = 0.08, 0.07
DRAWER_Y = 0.17              # tray centre when closed (front face flush with the cabinet front at y=0.10)
DRAWER_TRAVEL = 0.13
DRAWER_FLOOR = 0.009         # top of the tray floor
DRAWER_WALL_TOP = 0.057
HANDLE_Z = 0.04
HANDLE_GAP_Y = -0.092        # tray-local y of the gap between handle bar and front face
HANDLE_BAR_Y = -0.12         # tray-local y of the handle bar (radius 0.006)

COLORS = {"red": (0.85, 0.12, 0.1), "green": (0.15, 0.7, 0.2), "blue": (0.12, 0.3, 0.9),
          "yellow": (0.95, 0.8, 0.1)}
DISTRACTOR_COLORS = {"purple": (0.5, 0.2, 0.7), "white": (0.95, 0.95, 0.95), "cyan": (0.1, 0.8, 0.85),
                     "pink": (0.95, 0.5, 0.7), "black": (0.08, 0.08, 0.08)}
DISTRACTORS = ("ball", "bottle")

CANONICAL_TABLE = (0.72, 0.6, 0.46, 1.0)
CANONICAL_WALL = (0.82, 0.84, 0.86, 1.0)
TABLE_MATERIALS = ("table_plain", "table_grid", "table_noise", "table_fine")
WALL_MATERIALS = ("wall_plain", "wall_grid", "wall_noise")

CAMERA_POS = np.array([0.0, -0.5, 0.56])
CAMERA_TARGET = np.array([0.0, 0.0, 0.0])
CAMERA_FOVY = 45.0


@dataclass(frozen=True)
class SceneLayout:
    """What one family's scene contains."""

    objects: tuple[str, ...]          # graspable slots, e.g. ("cube0", "cube1", "can0")
    plate: bool = False
    towel: bool = False
    basket: bool = False
    cabinet: bool = False
    markers: int = 0                  # identical candidate pads ("marker0", ...): the goal image says which

    @property
    def marker_names(self) -> tuple[str, ...]:
        return tuple(f"marker{i}" for i in range(self.markers))


def shape_of(slot: str) -> str:
    return slot.rstrip("0123456789")


def camera_xyaxes(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    forward = (target - pos) / np.linalg.norm(target - pos)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.concatenate([right, up])


def _fmt(values) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _object_xml(slot: str) -> str:
    shape = shape_of(slot)
    geom = (f'type="box" size="{CUBE_HALF} {CUBE_HALF} {CUBE_HALF}"' if shape == "cube"
            else f'type="cylinder" size="{CAN_RADIUS} {CAN_HALF}"')
    return (f'<body name="{slot}" pos="0 0 0.1"><freejoint name="{slot}"/>'
            f'<geom name="{slot}" {geom} class="object"/></body>')


def _distractor_xml(name: str) -> str:
    geom = ('type="sphere" size="0.022" condim="6"' if name == "ball" else 'type="cylinder" size="0.018 0.035"')
    return (f'<body name="{name}" pos="0 0 -0.5"><freejoint name="{name}"/>'
            f'<geom name="{name}" {geom} class="object"/></body>')


def _box(name: str, half, pos, extra: str = "") -> str:
    return f'<geom name="{name}" type="box" size="{_fmt(half)}" pos="{_fmt(pos)}" {extra}/>'


def _cabinet_xml() -> str:
    hx, hy, y = CABINET_HALF_X, CABINET_HALF_Y, CABINET_Y
    parts = [
        _box("cabinet_top", (hx + 0.005, hy, 0.005), (0, y, CABINET_TOP - 0.005)),
        _box("cabinet_side_l", (0.005, hy, 0.0375), (-hx, y, 0.0375)),
        _box("cabinet_side_r", (0.005, hy, 0.0375), (hx, y, 0.0375)),
        _box("cabinet_mid", (0.0025, hy, 0.0375), (0, y, 0.0375)),
        _box("cabinet_back", (hx, 0.005, 0.0375), (0, y + hy - 0.005, 0.0375)),
    ]
    cabinet = f'<body name="cabinet" childclass="fixture">{"".join(parts)}</body>'
    drawers = []
    for side, x in DRAWER_X.items():
        hx_d, hy_d = DRAWER_HALF_X, DRAWER_HALF_Y
        wall_h = (DRAWER_WALL_TOP - DRAWER_FLOOR) / 2
        wall_z = DRAWER_FLOOR + wall_h
        tray = [
            _box(f"drawer_{side}_floor", (hx_d, hy_d, 0.003), (0, 0, DRAWER_FLOOR - 0.003)),
            _box(f"drawer_{side}_front", (hx_d, 0.004, 0.033), (0, -hy_d + 0.004, 0.039), 'material="drawer_front"'),
            _box(f"drawer_{side}_back", (hx_d, 0.004, wall_h), (0, hy_d - 0.004, wall_z)),
            _box(f"drawer_{side}_wall_l", (0.004, hy_d, wall_h), (-hx_d + 0.004, 0, wall_z)),
            _box(f"drawer_{side}_wall_r", (0.004, hy_d, wall_h), (hx_d - 0.004, 0, wall_z)),
            _box(f"drawer_{side}_post_l", (0.004, 0.025, 0.004), (-0.035, -hy_d - 0.025, HANDLE_Z), 'material="handle"'),
            _box(f"drawer_{side}_post_r", (0.004, 0.025, 0.004), (0.035, -hy_d - 0.025, HANDLE_Z), 'material="handle"'),
            f'<geom name="drawer_{side}_handle" type="capsule" size="0.006" material="handle" '
            f'fromto="-0.04 {HANDLE_BAR_Y} {HANDLE_Z} 0.04 {HANDLE_BAR_Y} {HANDLE_Z}"/>',
        ]
        drawers.append(
            f'<body name="drawer_{side}" pos="{x} {DRAWER_Y} 0" childclass="drawer">'
            f'<joint name="drawer_{side}" type="slide" axis="0 -1 0" range="0 {DRAWER_TRAVEL}" '
            f'damping="4" frictionloss="0.3"/>{"".join(tray)}</body>')
    return cabinet + "".join(drawers)


def _basket_xml() -> str:
    h, w, z = BASKET_HALF, BASKET_WALL, BASKET_HEIGHT / 2
    parts = [
        _box("basket_floor", (h, h, BASKET_FLOOR / 2), (0, 0, BASKET_FLOOR / 2)),
        _box("basket_wall_n", (h, w, z), (0, h - w, z)),
        _box("basket_wall_s", (h, w, z), (0, -h + w, z)),
        _box("basket_wall_e", (w, h, z), (h - w, 0, z)),
        _box("basket_wall_w", (w, h, z), (-h + w, 0, z)),
    ]
    return f'<body name="basket" pos="0 0 0" childclass="fixture">{"".join(parts)}</body>'


def build_scene_xml(layout: SceneLayout, variant: bool, image_size: int) -> str:
    """MJCF for one family. `variant` adds the variant-aggregation textures and distractor objects."""
    bodies = [_object_xml(slot) for slot in layout.objects]
    if layout.plate:
        bodies.append(f'<body name="plate" childclass="fixture"><geom name="plate" type="cylinder" '
                      f'size="{PLATE_RADIUS} {PLATE_HALF}" pos="0 0 {PLATE_HALF}" rgba="0.97 0.97 0.95 1"/></body>')
    if layout.towel:
        bodies.append(f'<body name="towel" childclass="fixture"><geom name="towel" type="box" '
                      f'size="{TOWEL_HALF} {TOWEL_HALF} {TOWEL_THICK}" pos="0 0 {TOWEL_THICK}" material="towel"/></body>')
    for name in layout.marker_names:
        bodies.append(f'<body name="{name}" childclass="fixture"><geom name="{name}" type="cylinder" '
                      f'size="{MARKER_RADIUS} {MARKER_HALF}" pos="0 0 {MARKER_HALF}" rgba="{_fmt(MARKER_RGBA)}" '
                      'contype="0" conaffinity="0"/></body>')
    if layout.basket:
        bodies.append(_basket_xml())
    if layout.cabinet:
        bodies.append(_cabinet_xml())
    if variant:
        bodies += [_distractor_xml(name) for name in DISTRACTORS]
    contacts = ""
    if layout.cabinet:
        contacts = ("<contact>" + "".join(
            f'<exclude body1="{a}" body2="{b}"/>' for a, b in
            [("cabinet", "drawer_left"), ("cabinet", "drawer_right"), ("drawer_left", "drawer_right"),
             ("world", "drawer_left"), ("world", "drawer_right")]) + "</contact>")
    offscreen = max(640, image_size)
    fx, fy, fz = FINGER_HALF
    cam = _fmt(camera_xyaxes(CAMERA_POS, CAMERA_TARGET))
    return f"""
<mujoco model="gift_tabletop">
  <compiler angle="radian" autolimits="true" fusestatic="false"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <statistic center="0 0 0.1" extent="0.8"/>
  <visual>
    <global offwidth="{offscreen}" offheight="{offscreen}"/>
    <quality shadowsize="512" offsamples="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.25 0.25 0.25" specular="0 0 0"/>
  </visual>
  <default>
    <geom solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <default class="object"><geom density="600" friction="1 0.01 0.001" condim="4"/></default>
    <default class="fixture"><geom material="fixture"/></default>
    <default class="drawer"><geom material="drawer" density="300"/></default>
    <default class="finger"><geom type="box" size="{fx} {fy} {fz}" friction="1.5 0.1 0.002" condim="4" material="finger"/></default>
  </default>
  <asset>
    <texture name="tex_grid" type="2d" builtin="checker" rgb1="1 1 1" rgb2="0.78 0.78 0.78" width="64" height="64"/>
    <texture name="tex_fine" type="2d" builtin="checker" rgb1="1 1 1" rgb2="0.88 0.88 0.88" width="64" height="64"/>
    <texture name="tex_noise" type="2d" builtin="flat" rgb1="1 1 1" mark="random" random="0.25" markrgb="0.6 0.6 0.6" width="64" height="64"/>
    <texture name="tex_towel" type="2d" builtin="checker" rgb1="0.35 0.55 0.8" rgb2="0.9 0.9 0.92" width="32" height="32"/>
    <material name="table_plain" rgba="{_fmt(CANONICAL_TABLE)}"/>
    <material name="table_grid" texture="tex_grid" texrepeat="6 6" rgba="{_fmt(CANONICAL_TABLE)}"/>
    <material name="table_noise" texture="tex_noise" texrepeat="3 3" rgba="{_fmt(CANONICAL_TABLE)}"/>
    <material name="table_fine" texture="tex_fine" texrepeat="24 24" rgba="{_fmt(CANONICAL_TABLE)}"/>
    <material name="wall_plain" rgba="{_fmt(CANONICAL_WALL)}"/>
    <material name="wall_grid" texture="tex_grid" texrepeat="8 4" rgba="{_fmt(CANONICAL_WALL)}"/>
    <material name="wall_noise" texture="tex_noise" texrepeat="4 2" rgba="{_fmt(CANONICAL_WALL)}"/>
    <material name="towel" texture="tex_towel" texrepeat="3 3"/>
    <material name="fixture" rgba="0.55 0.36 0.2 1"/>
    <material name="drawer" rgba="0.93 0.9 0.84 1"/>
    <material name="drawer_front" rgba="0.6 0.45 0.32 1"/>
    <material name="handle" rgba="0.25 0.25 0.28 1"/>
    <material name="finger" rgba="0.3 0.3 0.33 1"/>
    <material name="hand" rgba="0.55 0.56 0.6 1"/>
  </asset>
  <worldbody>
    <light name="key" pos="0.25 -0.35 1.3" dir="-0.2 0.3 -1" cutoff="60" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1" castshadow="false"/>
    <camera name="front" pos="{_fmt(CAMERA_POS)}" xyaxes="{cam}" fovy="{CAMERA_FOVY}"/>
    <geom name="floor" type="plane" size="2 2 0.1" pos="0 0 -0.75" rgba="0.4 0.4 0.42 1" contype="0" conaffinity="0"/>
    <geom name="table" type="plane" size="0.5 0.42 0.01" material="table_plain"/>
    <geom name="table_edge" type="box" size="0.5 0.42 0.025" pos="0 0 -0.0255" rgba="0.35 0.27 0.2 1" contype="0" conaffinity="0"/>
    <geom name="wall" type="box" size="1.5 0.01 0.8" pos="0 0.46 0.0" material="wall_plain" contype="0" conaffinity="0"/>
    <body name="mocap" mocap="true" pos="0 0 0.2"/>
    <body name="hand" pos="0 0 0.2" gravcomp="1">
      <freejoint name="hand"/>
      <inertial pos="0 0 0.05" mass="0.4" diaginertia="0.002 0.002 0.002"/>
      <site name="grip" size="0.004" rgba="1 0 0 0"/>
      <geom name="palm" type="box" size="0.05 0.018 0.012" pos="0 0 0.072" material="hand"/>
      <geom name="stalk" type="cylinder" size="0.016 0.05" pos="0 0 0.134" material="hand"/>
      <camera name="wrist" pos="0 -0.05 0.055" xyaxes="1 0 0 0 0.9 0.45" fovy="75"/>
      <body name="finger_l" gravcomp="1">
        <joint name="finger_l" type="slide" axis="-1 0 0" range="0 {FINGER_OPEN}" damping="3"/>
        <geom name="finger_l" class="finger" pos="{-fx} 0 {fz - FINGERTIP_BELOW_GRIP}" mass="0.02"/>
      </body>
      <body name="finger_r" gravcomp="1">
        <joint name="finger_r" type="slide" axis="1 0 0" range="0 {FINGER_OPEN}" damping="3"/>
        <geom name="finger_r" class="finger" pos="{fx} 0 {fz - FINGERTIP_BELOW_GRIP}" mass="0.02"/>
      </body>
    </body>
    {"".join(bodies)}
  </worldbody>
  {contacts}
  <contact><exclude body1="finger_l" body2="finger_r"/></contact>
  <equality><weld body1="mocap" body2="hand" relpose="0 0 0 1 0 0 0" solref="0.01 1"/></equality>
  <actuator>
    <position name="finger_l" joint="finger_l" kp="200" ctrlrange="0 {FINGER_OPEN}" forcerange="-8 8"/>
    <position name="finger_r" joint="finger_r" kp="200" ctrlrange="0 {FINGER_OPEN}" forcerange="-8 8"/>
  </actuator>
</mujoco>
"""
