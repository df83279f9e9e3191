"""Envs of one scene share a renderer (gift_core/sim/render.py): frames equal those of the env's own renderer."""

import mujoco
import numpy as np
import pytest

from gift_core.sim.metaworld import MetaWorldEnv, _fast_look
from gift_core.sim.render import MAX_SCENES, shared_renderer
from gift_core.sim.tabletop.env import TabletopEnv


def own_frame(model, data, camera: str, size: int, setup=None) -> np.ndarray:
    with mujoco.Renderer(model, size, size) as renderer:
        if setup:
            setup(renderer)
        renderer.update_scene(data, camera=camera)
        return renderer.render()


@pytest.mark.parametrize("setting", ["visual_matching", "variant_aggregation"])
def test_tabletop_envs_sharing_a_renderer_render_their_own_look(setting):
    """Two envs of one scene in different episodes (colours, materials, lights and camera jitter are per
    episode in variant aggregation): each frame equals its own renderer's, with the other env rendered between."""
    first, second = TabletopEnv("move_near", setting, 64, wrist_camera=True), TabletopEnv("move_near", setting, 64, wrist_camera=True)
    assert first.renderer is second.renderer
    for seed in (1, 2):
        obs_first, _ = first.reset(seed=seed)
        obs_second, _ = second.reset(seed=seed + 10)
        for _ in range(3):
            obs_first, *_ = first.step(first.action_space.sample())
        assert not np.array_equal(obs_first["image"], obs_second["image"])
        for env, obs in ((first, obs_first), (second, obs_second)):
            assert np.array_equal(obs["image"], own_frame(env.model, env.data, "front", 64))
            assert np.array_equal(obs["wrist_image"], own_frame(env.model, env.data, "wrist", 64))


def test_metaworld_envs_sharing_a_renderer_render_their_own_look():
    first, second = MetaWorldEnv("push-v3", "variant_aggregation", 64), MetaWorldEnv("push-v3", "variant_aggregation", 64)
    first.reset(seed=3)
    second.reset(seed=4)
    for env in (first, second):
        frame = env.observation()["image"]
        own = own_frame(env._env.model, env._env.data, "corner2", 64, _fast_look)[::-1, ::-1]
        assert np.array_equal(frame, own)
    assert not np.array_equal(first.observation()["image"], second.observation()["image"])


def test_the_least_recently_used_renderer_is_closed_beyond_the_limit():
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    oldest = shared_renderer("lru-0", model, 16)
    for i in range(1, MAX_SCENES + 1):
        shared_renderer(f"lru-{i}", model, 16)
    with pytest.raises(RuntimeError, match="after close"):
        oldest.render()
    assert shared_renderer("lru-0", model, 16) is not oldest
