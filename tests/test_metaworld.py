"""Meta-World adapter: contract, seeded determinism, look settings, experts through run_expert."""

import mujoco
import numpy as np
import pytest
from metaworld.env_dict import ALL_V3_ENVIRONMENTS

from gift_core.sim.base import EpisodeSpec
from gift_core.sim.metaworld import MAX_EPISODE_STEPS, STATE_DIM, TASKS, MetaWorldBenchmark, MetaWorldEnv
from gift_core.sim.registry import get_benchmark, make_env
from gift_core.sim.rollout import first_observation, run_expert


def reset_frame(task: str, seed: int, setting: str = "visual_matching") -> tuple[dict, np.ndarray]:
    env = make_env("metaworld", task, setting)
    try:
        obs, _ = env.reset(seed=seed)
        return obs, env.raw_obs.copy()
    finally:
        env.close()


def test_benchmark_offers_ten_tasks_with_instructions():
    bench = get_benchmark("metaworld")
    assert len(bench.task_names()) >= 10
    assert bench.state_dim == STATE_DIM
    for task in bench.task_names():
        instruction, _ = TASKS[task]
        assert instruction[0].isupper() and len(instruction.split()) >= 2, task


def test_bad_task_setting_and_action_raise():
    with pytest.raises(ValueError, match="unknown Meta-World task 'fly-v3'"):
        MetaWorldEnv("fly-v3")
    with pytest.raises(ValueError, match="unknown setting 'sunny'"):
        MetaWorldEnv("reach-v3", setting="sunny")
    for make in (lambda: MetaWorldEnv("reach-v3", goal_site="faint"), lambda: MetaWorldBenchmark("faint")):
        with pytest.raises(ValueError, match=r"goal_site 'faint': valid \['shown', 'hidden'\]"):
            make()
    env = MetaWorldEnv("reach-v3")
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"shape \(7,\)"):
            env.step(np.zeros(4, np.float32))
    finally:
        env.close()


def test_same_seed_is_byte_identical_across_fresh_envs():
    # The second env is built after the first was closed: the case that used to render black.
    obs_a, raw_a = reset_frame("pick-place-v3", seed=3)
    obs_b, raw_b = reset_frame("pick-place-v3", seed=3)
    assert obs_a["image"].shape == (128, 128, 3) and obs_a["image"].dtype == np.uint8
    assert obs_a["state"].shape == (STATE_DIM,) and obs_a["state"].dtype == np.float32
    assert obs_b["image"].mean() > 40, "black frame"
    assert obs_a["image"].tobytes() == obs_b["image"].tobytes()
    assert obs_a["state"].tobytes() == obs_b["state"].tobytes()
    # The seed draws the task variation: another seed moves the puck and the goal.
    obs_c, raw_c = reset_frame("pick-place-v3", seed=4)
    assert not np.allclose(raw_a[4:7], raw_c[4:7]) and not np.allclose(raw_a[-3:], raw_c[-3:])
    assert obs_a["image"].tobytes() != obs_c["image"].tobytes()


@pytest.mark.parametrize("task", ["reach-v3", "push-v3"])
def test_the_first_frame_shows_the_goal_site_at_the_episodes_target(task):
    """Meta-World's reset moves the goal site in the model but not in the data: rendered as it was, the first
    frame showed the site where an earlier draw put it, so the target could not be read from it."""
    env = make_env("metaworld", task)
    try:
        for seed in (3, 4):
            obs, _ = env.reset(seed=seed)
            u = env.unwrapped._env
            site = mujoco.mj_name2id(u.model, mujoco.mjtObj.mjOBJ_SITE, "goal")
            np.testing.assert_allclose(u.data.site_xpos[site], u._target_pos, atol=1e-6)
            mujoco.mj_forward(u.model, u.data)     # every derived quantity current: the same frame
            assert env.unwrapped.observation()["image"].tobytes() == obs["image"].tobytes()
    finally:
        env.close()


def frame_after_moving_the_goal_site(env, offset) -> np.ndarray:
    """The current frame with the goal site drawn `offset` away from the target (physics untouched)."""
    u = env.unwrapped._env
    u.model.site("goal").pos = u._target_pos + np.asarray(offset)
    mujoco.mj_kinematics(u.model, u.data)
    return env.unwrapped.observation()["image"]


@pytest.mark.parametrize("task", ["reach-v3", "push-v3"])
def test_metaworld_goal_hidden_shows_no_trace_of_the_target_site(task):
    """metaworld_goal_hidden: moving the goal site changes no pixel (it changes Meta-World's frame), and the
    experts' episodes keep every state, action and success of Meta-World's."""
    hidden, shown = make_env("metaworld_goal_hidden", task), make_env("metaworld", task)   # shown built after
    try:
        assert get_benchmark("metaworld_goal_hidden").name == "metaworld_goal_hidden"
        for env in (hidden, shown):
            env.reset(seed=5)
        first = [env.unwrapped.observation()["image"] for env in (hidden, shown)]
        assert first[0].tobytes() != first[1].tobytes()
        moved = [frame_after_moving_the_goal_site(env, (0.1, -0.05, 0.05)) for env in (hidden, shown)]
        assert moved[0].tobytes() == first[0].tobytes()
        assert moved[1].tobytes() != first[1].tobytes()
    finally:
        hidden.close(), shown.close()
    runs = [run_expert(EpisodeSpec(benchmark, task, "visual_matching", seed=5))
            for benchmark in ("metaworld_goal_hidden", "metaworld")]
    assert runs[0].success and runs[1].success
    for field in ("states", "actions"):
        assert getattr(runs[0], field).tobytes() == getattr(runs[1], field).tobytes()
    assert runs[0].goal_image.tobytes() != runs[0].first_image.tobytes()   # the goal frame still shows the arm move


def test_reset_after_steps_replays_the_episode():
    env = MetaWorldEnv("push-v3")
    try:
        first, info = env.reset(seed=7)
        assert info == {"instruction": TASKS["push-v3"][0], "task": "push-v3", "success": False}
        rng = np.random.default_rng(0)
        actions = rng.uniform(-1, 1, size=(5, 7)).astype(np.float32)
        run_a = [env.step(a)[0]["image"] for a in actions]
        again, _ = env.reset(seed=7)
        run_b = [env.step(a)[0]["image"] for a in actions]
        assert again["image"].tobytes() == first["image"].tobytes()
        assert all(a.tobytes() == b.tobytes() for a, b in zip(run_a, run_b))
        assert run_a[-1].tobytes() != first["image"].tobytes()   # the arm moved
    finally:
        env.close()


def test_rotation_dims_are_ignored_and_gripper_is_mapped():
    env = MetaWorldEnv("reach-v3")
    try:
        env.reset(seed=1)
        plain = env.step(np.array([0.5, 0, 0, 0, 0, 0, 1], np.float32))[0]["state"]
        env.reset(seed=1)
        rotated = env.step(np.array([0.5, 0, 0, 1, -1, 1, 1], np.float32))[0]["state"]
        assert plain.tobytes() == rotated.tobytes()
        env.reset(seed=1)
        opened = env.step(np.array([0.5, 0, 0, 0, 0, 0, -1], np.float32))[0]["state"]
        assert opened[3] > plain[3]          # obs[3] is the gripper opening: -1 opens, +1 closes
    finally:
        env.close()


def test_variant_aggregation_changes_look_not_physics():
    base, raw_base = reset_frame("drawer-open-v3", seed=2)
    variant, raw_variant = reset_frame("drawer-open-v3", seed=2, setting="variant_aggregation")
    variant_again, _ = reset_frame("drawer-open-v3", seed=2, setting="variant_aggregation")
    other_variant, _ = reset_frame("drawer-open-v3", seed=3, setting="variant_aggregation")
    assert np.array_equal(raw_base, raw_variant)
    assert np.abs(base["image"].astype(int) - variant["image"].astype(int)).mean() > 2
    assert variant["image"].tobytes() == variant_again["image"].tobytes()
    assert variant["image"].tobytes() != other_variant["image"].tobytes()


def test_run_expert_round_trip_to_episode():
    spec = EpisodeSpec("metaworld", "reach-v3", "visual_matching", seed=11)
    episode = run_expert(spec)
    start, info = first_observation(spec)
    assert episode.success and len(episode) < MAX_EPISODE_STEPS
    assert episode.instruction == info["instruction"] == TASKS["reach-v3"][0]
    assert episode.images.shape == (len(episode), 128, 128, 3)
    assert episode.states.shape == (len(episode), STATE_DIM)
    assert episode.first_image.tobytes() == start["image"].tobytes()
    assert np.all(episode.actions[:, 3:6] == 0) and np.all(np.abs(episode.actions) <= 1)
    assert np.all(episode.actions[-1, :6] == 0)                 # the hold action closes the episode
    assert episode.goal_image.tobytes() != episode.first_image.tobytes()


@pytest.mark.slow
def test_experts_succeed_on_fixed_seeds():
    """Every task on 2 fixed seeds at 64 px (the report's measurement used 20 per task at 128 px)."""
    seeds = [1000, 1001]
    results = {task: [run_expert(EpisodeSpec("metaworld", task, "visual_matching", s), image_size=64).success
                      for s in seeds] for task in TASKS}
    overall = np.mean([ok for oks in results.values() for ok in oks])
    assert overall >= 0.9, results
    assert all(any(oks) for oks in results.values()), results


def test_contact_test_reads_the_arrays_as_meta_world_reads_its_contacts():
    """touching_object (arrays at once) answers as Meta-World's own loop over contacts, through a grasp."""
    env = MetaWorldEnv("pick-place-v3")
    obs, _ = env.reset(seed=5)
    expert = MetaWorldBenchmark().expert(env)
    own = ALL_V3_ENVIRONMENTS["pick-place-v3"].touching_object
    answers = []
    for _ in range(60):
        obs, *_ = env.step(expert(obs), render=False)
        mw = env._env
        for geom in (mw._get_id_main_object(), mw.model.geom("leftpad_geom").id):
            answers.append(mw.touching_object(geom))
            assert answers[-1] == own(mw, geom)
    assert any(answers) and not all(answers)
