"""TabletopEnv: one task family of the tabletop scene behind gymnasium's API."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np

from gift_core.sim.base import SETTINGS, action_space, checked_action
from gift_core.sim.render import render, shared_renderer
from gift_core.sim.tabletop import scene
from gift_core.sim.tabletop.scene import shape_of
from gift_core.sim.tabletop.tasks import FAMILIES, SUCCESS, TaskInstance, sample_colors, sample_task, well_posed

POS_SCALE = 0.02             # metres per unit action per control step (0.2 m/s at 10 Hz)
ROT_SCALE = 0.1              # radians per unit action per control step
CONTROL_DT = 0.1             # 10 Hz, gift_core.data.format.FPS
SUBSTEPS = 50                # physics steps of 2 ms per control step
MAX_EPISODE_STEPS = 120
STATE_DIM = 7                # grip xyz, hand roll/pitch/yaw, finger opening

WORKSPACE_LOW = np.array([-0.32, -0.32, scene.FINGERTIP_BELOW_GRIP + 0.001])
WORKSPACE_HIGH = np.array([0.32, 0.32, 0.3])
RPY_LIMIT = np.array([0.35, 0.35, np.pi / 2])
STATE_LOW = (-0.5, -0.5, -0.1, -np.pi, -np.pi, -np.pi, 0.0)
STATE_HIGH = (0.5, 0.5, 0.5, np.pi, np.pi, np.pi, 2 * scene.FINGER_OPEN + 0.01)
LEASH = 0.04                 # the mocap target never runs further than this ahead of the hand

FOOTPRINT = {"cube": 0.029, "can": scene.CAN_RADIUS, "plate": scene.PLATE_RADIUS, "towel": 0.092,
             "basket": 0.106, "ball": 0.022, "bottle": 0.018, "marker": scene.MARKER_RADIUS}
CLEARANCE = 0.035            # free space between footprints, room for the open fingers
OPEN_REGION = ((-0.22, 0.22), (-0.2, 0.16))
CABINET_REGION = ((-0.22, 0.22), (-0.26, -0.14))
# Objects and fixtures stand on a grid of slots, jittered, as SIMPLER's episodes draw from a few layouts:
# which slot holds the named object varies, but a policy need not regress a continuous position.
OPEN_SLOTS = [(x, y) for y in (-0.13, 0.07) for x in (-0.17, 0.0, 0.17)]
CABINET_SLOTS = [(x, -0.2) for x in (-0.17, 0.0, 0.17)]
SLOT_JITTER = 0.01
CUBE_YAW = 0.3               # cubes stand turned by up to this much (radians)


def quat_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """Quaternion of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, rpy, "XYZ")
    return quat


def rpy_from_mat(mat: np.ndarray) -> np.ndarray:
    r = mat.reshape(3, 3)
    return np.array([np.arctan2(r[2, 1], r[2, 2]), -np.arcsin(np.clip(r[2, 0], -1, 1)), np.arctan2(r[1, 0], r[0, 0])])


def clear_of(xy: np.ndarray, radius: float, placed) -> bool:
    """Whether a footprint at `xy` keeps CLEARANCE from every placed (centre, radius) one."""
    return all(np.linalg.norm(xy - p) > radius + r + CLEARANCE for p, r in placed)


def sample_slots(radii: list[float], slots: list[tuple[float, float]], rng: np.random.Generator) -> list[np.ndarray]:
    """Distinct slots, each jittered by up to SLOT_JITTER, whose footprints keep CLEARANCE from each other."""
    if len(radii) > len(slots):
        raise ValueError(f"{len(radii)} footprints do not fit {len(slots)} slots")
    for _ in range(200):
        chosen = rng.permutation(len(slots))[:len(radii)]
        centres = [np.asarray(slots[i]) + rng.uniform(-SLOT_JITTER, SLOT_JITTER, 2) for i in chosen]
        if all(clear_of(centres[i], radii[i], zip(centres[:i], radii[:i])) for i in range(len(radii))):
            return centres
    raise RuntimeError(f"cannot place footprints {radii} on slots {slots}")


def sample_positions(radii: list[float], region, rng: np.random.Generator,
                     fixed: list[tuple[np.ndarray, float]] = ()) -> list[np.ndarray]:
    """Centres in `region` ((x_lo, x_hi), (y_lo, y_hi)) whose footprints keep CLEARANCE from each
    other and from the `fixed` (centre, radius) ones."""
    (x_lo, x_hi), (y_lo, y_hi) = region
    for _ in range(200):
        placed = list(fixed)
        for radius in radii:
            for _ in range(200):
                xy = np.array([rng.uniform(x_lo, x_hi), rng.uniform(y_lo, y_hi)])
                if clear_of(xy, radius, placed):
                    placed.append((xy, radius))
                    break
            else:
                break
        if len(placed) == len(fixed) + len(radii):
            return [xy for xy, _ in placed[len(fixed):]]
    raise RuntimeError(f"cannot place footprints {radii} in region {region}")


class TabletopEnv(gym.Env):
    """A mocap-driven parallel gripper over a table; one task family, one evaluation setting."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(1 / CONTROL_DT)}

    def __init__(self, family: str, setting: str = "visual_matching", image_size: int = 128,
                 wrist_camera: bool = False, max_episode_steps: int = MAX_EPISODE_STEPS):
        if family not in FAMILIES:
            raise ValueError(f"unknown tabletop task {family!r}; valid tasks: {list(FAMILIES)}")
        if setting not in SETTINGS:
            raise ValueError(f"unknown setting {setting!r}; valid settings: {list(SETTINGS)}")
        self.family = FAMILIES[family]
        self.setting = setting
        self.variant = setting == "variant_aggregation"
        self.image_size = image_size
        self.wrist_camera = wrist_camera
        self.max_episode_steps = max_episode_steps
        self.render_mode = "rgb_array"

        layout = self.family.layout
        xml = scene.build_scene_xml(layout, self.variant, image_size)
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self._scene = ("tabletop", xml)   # envs of one scene share a renderer (gift_core/sim/render.py)
        self._finger_geoms = {self.model.geom("finger_l").id, self.model.geom("finger_r").id}
        self._grip_site = self.model.site("grip").id
        self._hand_body = self.model.body("hand").id

        image = gym.spaces.Box(0, 255, (image_size, image_size, 3), np.uint8)
        state = gym.spaces.Box(np.array(STATE_LOW, np.float32), np.array(STATE_HIGH, np.float32))
        spaces = {"image": image, "state": state}
        if wrist_camera:
            spaces["wrist_image"] = image
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = action_space()

        self.task: TaskInstance | None = None
        self.steps = 0
        self._target_pos = np.zeros(3)
        self._target_rpy = np.zeros(3)

    # ---- privileged accessors (used by success checks and the scripted expert) ----

    def object_pos(self, slot: str) -> np.ndarray:
        return self.data.body(slot).xpos.copy()

    def object_yaw(self, slot: str) -> float:
        return float(rpy_from_mat(self.data.body(slot).xmat)[2])

    def object_speed(self, slot: str) -> float:
        adr = self.model.jnt_dofadr[self.model.joint(slot).id]
        return float(np.linalg.norm(self.data.qvel[adr:adr + 3]))

    def rest_height(self, slot: str) -> float:
        """Centre height of the object standing on the table."""
        return scene.OBJECT_HALF_HEIGHT[shape_of(slot)]

    def fixture_pos(self, name: str) -> np.ndarray:
        return self.data.body(name).xpos.copy()

    def drawer_opening(self, side: str) -> float:
        return float(self.data.joint(f"drawer_{side}").qpos[0])

    def finger_contacts(self, slot: str) -> int:
        """How many fingers touch the object."""
        geom = self.model.geom(slot).id
        touching = set()
        for g1, g2 in self.data.contact.geom[: self.data.ncon]:
            if g1 == geom and g2 in self._finger_geoms:
                touching.add(g2)
            elif g2 == geom and g1 in self._finger_geoms:
                touching.add(g1)
        return len(touching)

    def grip_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._grip_site].copy()

    def hand_rpy(self) -> np.ndarray:
        return rpy_from_mat(self.data.xmat[self._hand_body])

    def finger_opening(self) -> float:
        return float(self.data.joint("finger_l").qpos[0] + self.data.joint("finger_r").qpos[0])

    # ---- gymnasium API ----

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # Two streams per episode: the task (layout, colours, instruction) is the same in both
        # settings for a seed; the look (variant aggregation only) is drawn separately.
        episode = int(self.np_random.integers(2**32))
        family_index = list(FAMILIES).index(self.family.name)
        rng = np.random.default_rng([episode, family_index, 0])
        look = np.random.default_rng([episode, family_index, 1])
        mujoco.mj_resetData(self.model, self.data)
        if self.variant:
            self._draw_variation(look)
        colors = sample_colors(self.family.layout, rng)
        for slot, color in colors.items():
            self.model.geom_rgba[self.model.geom(slot).id] = (*scene.COLORS[color], 1.0)
        self.task = sample_task(self.family, colors, rng)
        self._place_scene(rng, look)

        start = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.12, -0.06), rng.uniform(0.17, 0.2)])
        self._target_pos, self._target_rpy = start, np.zeros(3)
        self._set_free_joint("hand", start, quat_from_rpy(self._target_rpy))
        self.data.mocap_pos[0], self.data.mocap_quat[0] = start, quat_from_rpy(self._target_rpy)
        self.data.joint("finger_l").qpos[0] = self.data.joint("finger_r").qpos[0] = scene.FINGER_OPEN
        self.data.ctrl[:] = scene.FINGER_OPEN
        mujoco.mj_forward(self.model, self.data)
        mujoco.mj_step(self.model, self.data, nstep=SUBSTEPS // 2)   # let contacts settle
        self.steps = 0
        return self.observation(), self._info(False)

    def step(self, action, render: bool = True):
        """gymnasium's step; render=False leaves the camera images out of the observation (state only)."""
        success = self.simulate(action)
        truncated = self.steps >= self.max_episode_steps and not success
        return self.observation(render), float(success), success, truncated, self._info(success)

    def simulate(self, action) -> bool:
        """Apply one control step of `action` to the physics (no rendering); return task success."""
        if self.task is None:
            raise RuntimeError("call reset() before step()")
        action = checked_action(action, np.float64)
        grip = self.grip_pos()
        target = np.clip(self._target_pos + action[:3] * POS_SCALE, grip - LEASH, grip + LEASH)
        self._target_pos = np.clip(target, WORKSPACE_LOW, WORKSPACE_HIGH)
        self._target_rpy = np.clip(self._target_rpy + action[3:6] * ROT_SCALE, -RPY_LIMIT, RPY_LIMIT)
        self.data.mocap_pos[0] = self._target_pos
        self.data.mocap_quat[0] = quat_from_rpy(self._target_rpy)
        self.data.ctrl[:] = scene.FINGER_OPEN * (1.0 - action[6]) / 2.0
        mujoco.mj_step(self.model, self.data, nstep=SUBSTEPS)
        self.steps += 1
        return SUCCESS[self.family.name](self, self.task)

    def render(self) -> np.ndarray:
        return self._render("front")

    @property
    def renderer(self) -> mujoco.Renderer:
        return shared_renderer(self._scene, self.model, self.image_size)

    def close(self):
        pass   # the renderer is shared by the scene's envs (closed by gift_core/sim/render.py)

    # ---- internals ----

    def _info(self, success: bool) -> dict:
        return {"instruction": self.task.instruction, "task": self.family.name, "success": bool(success)}

    def _render(self, camera: str) -> np.ndarray:
        return render(self.renderer, self.model, self.data, camera)

    def observation(self, render: bool = True) -> dict:
        """The current observation; render=False leaves the camera images out (state only)."""
        state = np.concatenate([self.grip_pos(), self.hand_rpy(), [self.finger_opening()]]).astype(np.float32)
        if not render:
            return {"state": state}
        obs = {"image": self._render("front"), "state": state}
        if self.wrist_camera:
            obs["wrist_image"] = self._render("wrist")
        return obs

    def _set_free_joint(self, name: str, pos, quat) -> None:
        adr = self.model.jnt_qposadr[self.model.joint(name).id]
        self.data.qpos[adr:adr + 7] = [*pos, *quat]

    def _place_scene(self, rng: np.random.Generator, look: np.random.Generator) -> None:
        """Fixtures and objects on jittered slots; (variant) distractors anywhere free in the region."""
        layout = self.family.layout
        fixtures = [name for name in ("basket", "towel", "plate") if getattr(layout, name)] + list(layout.marker_names)
        items = fixtures + list(layout.objects)
        region, slots = (CABINET_REGION, CABINET_SLOTS) if layout.cabinet else (OPEN_REGION, OPEN_SLOTS)
        radii = [FOOTPRINT[shape_of(name)] for name in items]
        positions = sample_slots(radii, slots, rng)
        while not well_posed(self.task, dict(zip(items, positions))):
            positions = sample_slots(radii, slots, rng)
        yaws = [rng.uniform(-CUBE_YAW, CUBE_YAW) if shape_of(name) == "cube" else rng.uniform(-np.pi, np.pi) for name in items]
        distractors = [d for d in scene.DISTRACTORS if self.variant and look.random() < 0.7]
        extra = sample_positions([FOOTPRINT[d] for d in distractors], region, look, list(zip(positions, radii)))
        for name, xy, yaw in zip(items + distractors, positions + extra, yaws + [0.0] * len(extra)):
            if name in fixtures:
                self.model.body_pos[self.model.body(name).id] = (*xy, 0.0)
            else:
                self._set_free_joint(name, (*xy, self.rest_height(name)), quat_from_rpy(np.array([0.0, 0.0, yaw])))
        parked = [d for d in scene.DISTRACTORS if self.variant and d not in distractors]
        for i, name in enumerate(parked):   # out of view, on the table plane beyond its visible edge
            self._set_free_joint(name, (1.0 + 0.2 * i, 0.0, self.rest_height(name)), (1, 0, 0, 0))
        if layout.cabinet:
            for side in scene.DRAWER_X:
                closing = self.task.direction == "close"
                self.data.joint(f"drawer_{side}").qpos[0] = rng.uniform(0.1, 0.125) if closing else 0.0

    def _draw_variation(self, rng: np.random.Generator) -> None:
        """Variant aggregation: lighting, table and wall look, camera pose jitter."""
        m = self.model
        table, wall = m.geom("table").id, m.geom("wall").id
        m.geom_matid[table] = m.material(scene.TABLE_MATERIALS[rng.integers(len(scene.TABLE_MATERIALS))]).id
        m.geom_matid[wall] = m.material(scene.WALL_MATERIALS[rng.integers(len(scene.WALL_MATERIALS))]).id
        for geom in (table, wall):
            grey = rng.uniform(0.35, 0.9)
            m.mat_rgba[m.geom_matid[geom]] = (*(0.5 * grey + 0.5 * rng.uniform(0.2, 1.0, 3)), 1.0)
        for name in scene.DISTRACTORS:
            colors = list(scene.DISTRACTOR_COLORS.values())
            m.geom_rgba[m.geom(name).id] = (*colors[rng.integers(len(colors))], 1.0)
        light = m.light("key").id
        m.light_pos[light] = (rng.uniform(-0.4, 0.4), rng.uniform(-0.5, 0.1), rng.uniform(1.0, 1.5))
        m.light_dir[light] = -m.light_pos[light] / np.linalg.norm(m.light_pos[light])
        m.light_diffuse[light] = rng.uniform(0.3, 0.85) * rng.uniform(0.85, 1.0, 3)
        m.vis.headlight.ambient[:] = rng.uniform(0.2, 0.45)
        cam = m.camera("front").id
        pos = scene.CAMERA_POS + rng.uniform(-0.015, 0.015, 3)
        axes = scene.camera_xyaxes(pos, scene.CAMERA_TARGET + rng.uniform(-0.015, 0.015, 3))
        right, up = axes[:3], axes[3:]
        mujoco.mju_mat2Quat(m.cam_quat[cam], np.stack([right, up, np.cross(right, up)], axis=1).flatten())
        m.cam_pos[cam] = pos
