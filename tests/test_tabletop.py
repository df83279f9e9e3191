"""Tabletop benchmark: contract, determinism, settings, action scaling, success semantics, experts."""

import dataclasses
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from gift_core.sim.base import SETTINGS, EpisodeSpec
from gift_core.sim.registry import get_benchmark, make_env
from gift_core.sim.rollout import run_expert
from gift_core.sim.tabletop import TabletopEnv
from gift_core.sim.tabletop.env import MAX_EPISODE_STEPS, POS_SCALE, ROT_SCALE, STATE_DIM
from gift_core.sim.tabletop.expert import WaypointExpert, make_expert, plan
from gift_core.sim.tabletop.tasks import CANDIDATES, SUCCESS, goal_positions, goal_sources_for

FAMILIES = ["pick", "move_near", "drawer", "put_in_drawer", "stack", "put_on", "put_in_basket", "place_at_goal"]


def frames_after(setting: str, seed: int, actions: np.ndarray) -> tuple[list[bytes], list[bytes], str]:
    env = make_env("tabletop", "put_on", setting)
    try:
        obs, info = env.reset(seed=seed)
        images, states = [obs["image"].tobytes()], [obs["state"].tobytes()]
        for action in actions:
            obs, *_ = env.step(action)
            images.append(obs["image"].tobytes()); states.append(obs["state"].tobytes())
        return images, states, info["instruction"]
    finally:
        env.close()


def test_benchmark_contract():
    bench = get_benchmark("tabletop")
    assert bench.task_names() == FAMILIES
    assert bench.state_dim == STATE_DIM == 7 and bench.max_episode_steps == MAX_EPISODE_STEPS
    env = bench.make_env("stack", wrist_camera=True, image_size=96)
    try:
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs) and env.action_space.shape == (7,)
        assert obs["image"].shape == obs["wrist_image"].shape == (96, 96, 3)
        assert obs["image"].mean() > 40 and obs["wrist_image"].mean() > 20, "black frame"
        assert set(info) >= {"instruction", "task", "success"} and info["task"] == "stack"
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and (reward, terminated, truncated) == (0.0, False, False)
    finally:
        env.close()


def test_passes_gymnasium_env_checker():
    env = TabletopEnv("put_in_drawer", "variant_aggregation")
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*render modes.*")   # needs gymnasium.make
            check_env(env)
    finally:
        env.close()


def test_bad_task_setting_and_action_raise():
    with pytest.raises(ValueError, match=r"unknown tabletop task 'juggle'.*'pick'.*'put_in_basket'"):
        TabletopEnv("juggle")
    with pytest.raises(ValueError, match=r"unknown setting 'sunny'.*visual_matching"):
        TabletopEnv("pick", setting="sunny")
    with pytest.raises(ValueError, match=r"unknown task family.*'juggle'.*'move_near'"):
        make_env("tabletop", "juggle")
    env = TabletopEnv("pick")
    try:
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros(7))
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"shape \(7,\)"):
            env.step(np.zeros(4))
    finally:
        env.close()


def test_same_seed_is_byte_identical_across_fresh_envs():
    actions = np.random.default_rng(0).uniform(-1, 1, size=(6, 7))
    images_a, states_a, _ = frames_after("variant_aggregation", 5, actions)
    images_b, states_b, _ = frames_after("variant_aggregation", 5, actions)   # built after the first closed
    assert images_a == images_b and states_a == states_b
    images_c, states_c, _ = frames_after("variant_aggregation", 6, actions)
    assert images_c[0] != images_a[0] and states_c[0] != states_a[0]
    assert images_a[-1] != images_a[0]   # the gripper moved


def test_settings_share_the_task_but_not_the_look():
    looks = {}
    for setting in SETTINGS:
        env = TabletopEnv("put_in_basket", setting)
        try:
            for seed in (0, 1):
                obs, info = env.reset(seed=seed)
                table = env.model.mat_rgba[env.model.geom_matid[env.model.geom("table").id]].copy()
                layout = [env.object_pos(slot).round(4).tolist() for slot in env.family.layout.objects]
                looks[setting, seed] = (info["instruction"], layout, obs["image"], table)
        finally:
            env.close()
    for seed in (0, 1):
        vm, va = looks["visual_matching", seed], looks["variant_aggregation", seed]
        assert vm[:2] == va[:2]                                     # same instruction and layout
        assert not np.array_equal(vm[2], va[2])                     # different pixels
    assert np.array_equal(looks["visual_matching", 0][3], looks["visual_matching", 1][3])   # canonical look
    assert not np.array_equal(looks["variant_aggregation", 0][3], looks["variant_aggregation", 1][3])


@pytest.mark.parametrize("family", FAMILIES)
def test_instructions_name_the_scenes_objects(family):
    env = TabletopEnv(family)
    try:
        instructions = set()
        for seed in range(8):
            _, info = env.reset(seed=seed)
            task = env.task
            assert len(set(task.names.values())) == len(task.names) >= (1 if family in ("pick", "place_at_goal") else 2)
            if task.target:
                assert task.names[task.target] in info["instruction"]
            if family in ("drawer", "put_in_drawer"):
                assert f"{task.reference} drawer" in info["instruction"]
            instructions.add(info["instruction"])
        assert len(instructions) >= 4
    finally:
        env.close()


def test_action_scaling():
    env = TabletopEnv("pick")
    try:
        env.reset(seed=3)
        start = env.grip_pos()
        for _ in range(5):
            env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
        assert np.linalg.norm(env.grip_pos() - start) < 1e-3            # zero action holds still
        for _ in range(5):
            env.step(np.array([1.0, 0, -0.5, 0, 0, 1.0, -1.0]))
        moved = env.grip_pos() - start
        assert moved[0] == pytest.approx(5 * POS_SCALE, abs=0.01)
        assert moved[2] == pytest.approx(-2.5 * POS_SCALE, abs=0.01) and abs(moved[1]) < 0.003
        assert env.hand_rpy()[2] == pytest.approx(5 * ROT_SCALE, abs=0.02)
        opening = env.finger_opening()
        for _ in range(3):
            env.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
        assert opening > 0.06 and env.finger_opening() < 0.005            # +1 closes the gripper
    finally:
        env.close()


def run_misdirected(family: str, seed: int, **wrong) -> tuple[bool, bool]:
    """Roll the expert of the same scene with another target: (instructed success, other success)."""
    env = TabletopEnv(family)
    try:
        obs, _ = env.reset(seed=seed)
        true_task = env.task
        other_task = dataclasses.replace(true_task, **{k: v(true_task) for k, v in wrong.items()})
        env.task = other_task
        expert = WaypointExpert(env, plan(env))
        env.task = true_task
        success = False
        for _ in range(60):
            obs, _, success, _, _ = env.step(expert(obs))
        return success, SUCCESS[family](env, other_task)
    finally:
        env.close()


def test_success_needs_the_instructed_object_and_drawer():
    def other_drawer(task):
        return "left" if task.reference == "right" else "right"

    for seed in (2, 3):
        swapped = {"target": lambda task: task.reference, "reference": lambda task: task.target}
        assert run_misdirected("stack", seed, **swapped) == (False, True)       # the other cube on top
        assert run_misdirected("drawer", seed, reference=other_drawer) == (False, True)


def test_expert_episodes_through_run_expert():
    for family in FAMILIES:
        episode = run_expert(EpisodeSpec("tabletop", family, "visual_matching", 11), wrist_camera=family == "stack")
        assert episode.success, family
        assert 10 < len(episode) < MAX_EPISODE_STEPS, (family, len(episode))
        assert episode.images.shape == (len(episode), 128, 128, 3) and episode.states.shape == (len(episode), 7)
        assert np.abs(episode.actions).max() <= 1.0 and np.abs(np.diff(episode.actions[:-1, :3], axis=0)).mean() < 0.3
        assert not np.array_equal(episode.goal_image, episode.first_image)
        assert (episode.wrist_images is not None) == (family == "stack")


def expert_success_rate(family: str, setting: str, seeds: range) -> tuple[float, int]:
    """Success rate and longest episode of the expert; physics only (the expert reads state, not pixels)."""
    bench, env = get_benchmark("tabletop"), TabletopEnv(family, setting)
    try:
        successes, longest = 0, 0
        for seed in seeds:
            obs, _ = env.reset(seed=seed)
            expert = bench.expert(env)
            for step in range(1, env.max_episode_steps + 1):
                if env.simulate(expert(obs)):
                    successes += 1
                    break
            longest = max(longest, step)
        return successes / len(seeds), longest
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("setting", SETTINGS)
def test_experts_succeed_95_percent_on_every_family(setting):
    for family in FAMILIES:
        rate, longest = expert_success_rate(family, setting, range(100, 120))
        assert rate >= 0.95, f"{family}/{setting}: expert success {rate:.2f}"
        assert longest <= 100, f"{family}/{setting}: an expert episode took {longest} steps"


@pytest.mark.slow   # 48 expert episodes, ~5 s (make test-fast stays under 2 min)
def test_place_at_goal_only_the_goal_names_the_pad():
    """The goal-specified family: the expert that knows the target pad succeeds on >= 95% of seeds, one that
    guesses a random pad about 1 / CANDIDATES of the time, and the instruction never names the pad."""
    env, guesses = TabletopEnv("place_at_goal"), np.random.default_rng(0)
    try:
        informed = guessing = 0
        seeds = range(300, 324)
        for seed in seeds:
            for pad in (None, f"marker{guesses.integers(CANDIDATES)}"):
                obs, info = env.reset(seed=seed)
                assert "marker" not in info["instruction"] and env.task.names[env.task.target] in info["instruction"]
                expert = make_expert(env, pad)
                success = any(env.simulate(expert(obs)) for _ in range(80))
                if pad is None:
                    informed += success
                    assert not success or np.linalg.norm(env.object_pos("cube0")[:2] - goal_positions(env)["cube0"]) < 0.035
                else:
                    guessing += success
                    assert success == (pad == env.task.reference)   # success needs the right pad
        assert informed / len(seeds) >= 0.95
        assert 0.15 <= guessing / len(seeds) <= 0.55                # 1/3 expected; a binomial 99% band at 24
        assert goal_sources_for("place_at_goal", ["gt", "ours", "turbo", "susie", "degraded"]) == ["gt", "degraded"]
        assert goal_sources_for("stack", ["gt", "ours"]) == ["gt", "ours"]
    finally:
        env.close()
