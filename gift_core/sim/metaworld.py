"""Meta-World (PyPI `metaworld` 3.x) behind the benchmark contract: ten MT10-style tasks, scripted experts.

Look: the `corner2` camera moved closer to the table as in lerobot's integration, rendered by our
own `mujoco.Renderer` (one per task, shared by its envs: gift_core/sim/render.py) at `image_size` px
with shadows, reflections and multisampling off (speed), then flipped on both axes (that camera renders
upside down). Gymnasium's MujocoRenderer is not used: it never makes its GL context current, so an env
built after another was closed renders black frames.

Seeding: `reset(seed=s)` seeds the env's own generator, which draws the task variation (object and
goal positions, `_last_rand_vec`), so the same seed gives byte-identical frames and states.

Settings: `visual_matching` is Meta-World's one look. `variant_aggregation` keeps the physics and
perturbs the look per episode, drawn from the reset seed: light intensities and material colours.

Goal site: Meta-World draws each task's target as a small coloured site (reach-v3 red, push-v3 green), so the
first frame already shows where the target is. `goal_site="hidden"` (the registry's `metaworld_goal_hidden`)
makes that site transparent, and the physics, states, rewards and experts stay Meta-World's own. The target is
then named only by the goal image (the arm or the puck at it): a goal-specified variant, a departure from
Meta-World's look that serves as the positive control of goal conditioning (docs/goal-reading.md).

Actions: ours are 7-D (dx, dy, dz, droll, dpitch, dyaw, gripper); Meta-World takes (dx, dy, dz,
gripper effort) with the same sign (+1 closes). The rotation dims are ignored.
"""

from __future__ import annotations

import copy
import functools
import warnings

import gymnasium as gym
import metaworld.policies
import mujoco
import numpy as np
from metaworld.env_dict import ALL_V3_ENVIRONMENTS

from gift_core.sim.base import SETTINGS, ExpertPolicy, action_space, checked_action, observation_space
from gift_core.sim.render import render, shared_renderer

# task -> (instruction, scripted expert class in metaworld.policies). The instructions are lerobot's
# TASK_DESCRIPTIONS (lerobot/envs/metaworld_config.json, the same in 0.4.4 and 0.6.1). The tasks are Meta-World's MT10 with
# two swaps whose experts failed on 10% of seeded episodes: peg-insert-side-v3 (3/30) -> plate-slide-v3,
# door-open-v3 (2/20) -> door-close-v3.
TASKS: dict[str, tuple[str, str]] = {
    "reach-v3": ("Reach a goal position", "SawyerReachV3Policy"),
    "push-v3": ("Push the puck to a goal", "SawyerPushV3Policy"),
    "pick-place-v3": ("Pick and place a puck to a goal", "SawyerPickPlaceV3Policy"),
    "door-close-v3": ("Close a door with a revolving joint", "SawyerDoorCloseV3Policy"),
    "drawer-open-v3": ("Open a drawer", "SawyerDrawerOpenV3Policy"),
    "drawer-close-v3": ("Push and close a drawer", "SawyerDrawerCloseV3Policy"),
    "button-press-topdown-v3": ("Press a button from the top", "SawyerButtonPressTopdownV3Policy"),
    "window-open-v3": ("Push and open a window", "SawyerWindowOpenV3Policy"),
    "window-close-v3": ("Push and close a window", "SawyerWindowCloseV3Policy"),
    "plate-slide-v3": ("Slide a plate into a cabinet", "SawyerPlateSlideV3Policy"),
}

CAMERA = "corner2"
CAMERA_POS = (0.75, 0.075, 0.7)      # lerobot's closer placement of corner2
WRIST_CAMERA = "gripperPOV"
STATE_DIM = 8                        # hand xyz, gripper opening, zero padding
MAX_EPISODE_STEPS = 150              # the experts need at most 92 (seeds 100000+, 4 tasks)
GOAL_SITE = "goal"                   # the site Meta-World draws at a task's target
GOAL_SITE_LOOKS = ("shown", "hidden")

_COMPILED: dict[tuple, mujoco.MjModel] = {}   # (XML path, width, height) -> the model as compiled, never stepped


@functools.cache
def _task_class(task: str) -> type:
    """Meta-World's class for `task`, with the same episodes, faster: its model is compiled once per process
    and copied per env (a compile took 0.21 s, a copy is a memcpy of the same model), and its contact test
    reads MuJoCo's arrays."""
    base = ALL_V3_ENVIRONMENTS[task]

    def _initialize_simulation(self):
        key = (self.fullpath, self.width, self.height)
        if key not in _COMPILED:
            _COMPILED[key] = base._initialize_simulation(self)[0]
        model = copy.copy(_COMPILED[key])
        return model, mujoco.MjData(model)

    def touching_object(self, object_geom_id: int) -> bool:
        """Meta-World's own test (both pads push on the object: positive summed contact force), read from
        the contact arrays at once instead of one Python object per contact (0.24 ms -> 0.025 ms a call)."""
        pairs, efc_address = self.data.contact.geom, self.data.contact.efc_address
        on_object = (pairs == object_geom_id).any(1)
        forces = [sum(self.data.efc_force[efc_address[on_object & (pairs == self.model.geom(pad).id).any(1)]])
                  for pad in ("leftpad_geom", "rightpad_geom")]   # summed in contact order, as Meta-World does
        return 0 < forces[0] and 0 < forces[1]

    # the same name: Meta-World reads its task name from the class
    return type(base.__name__, (base,), {"_initialize_simulation": _initialize_simulation,
                                         "touching_object": touching_object,
                                         "__module__": base.__module__, "__qualname__": base.__qualname__})


def check_goal_site(goal_site: str) -> str:
    if goal_site not in GOAL_SITE_LOOKS:
        raise ValueError(f"goal_site {goal_site!r}: valid {list(GOAL_SITE_LOOKS)}")
    return goal_site


def _fast_look(renderer: mujoco.Renderer) -> None:
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False   # no visible change, faster


class MetaWorldEnv(gym.Env):
    """One Meta-World task with image + state observations and 7-D actions."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, task: str, setting: str = "visual_matching", image_size: int = 128,
                 wrist_camera: bool = False, max_episode_steps: int = MAX_EPISODE_STEPS, goal_site: str = "shown"):
        if task not in TASKS:
            raise ValueError(f"unknown Meta-World task {task!r}; valid: {list(TASKS)}")
        if setting not in SETTINGS:
            raise ValueError(f"unknown setting {setting!r}; valid settings: {list(SETTINGS)}")
        check_goal_site(goal_site)
        self.task, self.setting, self.wrist_camera = task, setting, wrist_camera
        self.instruction = TASKS[task][0]
        self.max_episode_steps = max_episode_steps

        self._env = _task_class(task)(render_mode=None)
        if not 0 < image_size <= self._env.model.vis.global_.offwidth:
            raise ValueError(f"image_size {image_size} must be in 1..{self._env.model.vis.global_.offwidth}")
        if max_episode_steps > self._env.max_path_length:
            raise ValueError(f"max_episode_steps {max_episode_steps} exceeds Meta-World's {self._env.max_path_length}")
        self._env._partially_observable = False     # goal position in the observation (the experts read it)
        del self._env.sawyer_observation_space      # cached at construction with the goal hidden
        self._env._freeze_rand_vec = False          # a new task variation at every reset...
        self._env.seeded_rand_vec = True            # ...drawn from the env's seeded generator
        self._env._set_task_called = True
        model = self._env.model
        model.cam_pos[model.camera(CAMERA).id] = CAMERA_POS
        model.vis.quality.offsamples = 0
        goal_site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, GOAL_SITE)   # -1: the task has none
        if goal_site == "hidden" and goal_site_id >= 0:
            model.site_rgba[goal_site_id, 3] = 0.0   # transparent: MuJoCo skips it when rendering
        self._base_look = (model.light_diffuse.copy(), model.vis.headlight.ambient.copy(), model.mat_rgba.copy())

        self.image_size = image_size
        self.raw_obs: np.ndarray | None = None
        self._steps = 0

        self.observation_space = observation_space(image_size, STATE_DIM, wrist_camera)
        self.action_space = action_space()

    def _render(self, camera: str) -> np.ndarray:
        """A frame by the renderer the envs of this task share (gift_core/sim/render.py)."""
        renderer = shared_renderer(("metaworld", self.task), self._env.model, self.image_size, _fast_look)
        return render(renderer, self._env.model, self._env.data, camera)

    def observation(self, render: bool = True) -> dict:
        """The current observation; render=False leaves the camera images out (state only)."""
        state = np.zeros(STATE_DIM, np.float32)
        state[:4] = self.raw_obs[:4]
        if not render:
            return {"state": state}
        obs = {"image": np.ascontiguousarray(self._render(CAMERA)[::-1, ::-1]), "state": state}
        if self.wrist_camera:
            obs["wrist_image"] = self._render(WRIST_CAMERA)
        return obs

    def _info(self, success: bool) -> dict:
        return {"instruction": self.instruction, "task": self.task, "success": success}

    def _set_look(self, rng: np.random.Generator | None) -> None:
        """Restore Meta-World's look; with `rng`, scale light intensities and tint every material."""
        light_diffuse, headlight_ambient, mat_rgba = (v.copy() for v in self._base_look)
        if rng is not None:
            light_diffuse *= rng.uniform(0.3, 1.8)
            headlight_ambient *= rng.uniform(0.3, 1.8)
            mat_rgba[:, :3] *= rng.uniform(0.5, 1.5, size=(len(mat_rgba), 3))
        model = self._env.model
        model.light_diffuse[:] = light_diffuse
        model.vis.headlight.ambient[:] = headlight_ambient
        model.mat_rgba[:] = np.clip(mat_rgba, 0.0, 1.0)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self._env.seed(seed)
        self.raw_obs, _ = self._env.reset()
        # Meta-World's reset moves the goal site in the model only: update the positions the renderer reads,
        # or the first frame shows the site where an earlier draw put it (positions only: the physics is unchanged)
        mujoco.mj_kinematics(self._env.model, self._env.data)
        self._set_look(self.np_random if self.setting == "variant_aggregation" else None)
        self._steps = 0
        return self.observation(), self._info(False)

    def step(self, action: np.ndarray, render: bool = True) -> tuple[dict, float, bool, bool, dict]:
        """gymnasium's step; render=False leaves the camera images out of the observation (state only)."""
        mw_action = checked_action(action)[[0, 1, 2, 6]]
        self.raw_obs, reward, _, _, mw_info = self._env.step(mw_action)
        self._steps += 1
        success = bool(mw_info["success"])
        truncated = self._steps >= self.max_episode_steps and not success
        return self.observation(render), float(reward), success, truncated, self._info(success)

    def close(self) -> None:
        self._env.close()


class MetaWorldBenchmark:
    """The registry's `metaworld` entry: ten tasks with lerobot's instructions and Meta-World's experts;
    `metaworld_goal_hidden` is the same with each task's goal site hidden."""

    state_dim = STATE_DIM
    max_episode_steps = MAX_EPISODE_STEPS

    def __init__(self, goal_site: str = "shown"):
        self.goal_site = check_goal_site(goal_site)
        self.name = "metaworld" if goal_site == "shown" else f"metaworld_goal_{goal_site}"

    def task_names(self) -> list[str]:
        return list(TASKS)

    def make_env(self, task: str, setting: str = "visual_matching", image_size: int = 128,
                 wrist_camera: bool = False) -> MetaWorldEnv:
        return MetaWorldEnv(task, setting, image_size, wrist_camera, self.max_episode_steps, self.goal_site)

    def expert(self, env: gym.Env) -> ExpertPolicy:
        """Meta-World's scripted policy for the task, reading the env's full 39-D observation."""
        mw_env: MetaWorldEnv = env.unwrapped
        policy = getattr(metaworld.policies, TASKS[mw_env.task][1])()

        def act(obs: dict) -> np.ndarray:
            with warnings.catch_warnings():   # the P-controllers saturate on purpose and warn each step
                warnings.simplefilter("ignore", UserWarning)
                mw_action = policy.get_action(mw_env.raw_obs)
            dx, dy, dz, grip = np.clip(mw_action, -1.0, 1.0)
            return np.array([dx, dy, dz, 0.0, 0.0, 0.0, grip], dtype=np.float32)

        return act
