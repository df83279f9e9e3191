"""LIBERO adapter (optional extra): skips with the reason when LIBERO or its assets are absent."""

import numpy as np
import pytest

from gift_core.sim import libero
from gift_core.sim.libero import STATE_DIM, LiberoBenchmark

reason = libero.missing_reason()
needs_libero = pytest.mark.skipif(reason is not None, reason=f"LIBERO unavailable: {reason}")


def test_bad_suite_and_setting_raise():
    with pytest.raises(ValueError, match="unknown LIBERO suite 'libero_99'"):
        LiberoBenchmark("libero_99")
    with pytest.raises(ValueError, match="LIBERO has one look"):
        libero.LiberoEnv("libero_goal", "turn_on_the_stove", setting="variant_aggregation")


@needs_libero
def test_config_is_written_without_prompt(tmp_path, monkeypatch):
    monkeypatch.delenv("LIBERO_CONFIG_PATH", raising=False)
    config = libero.configure(tmp_path)
    assert config == tmp_path / "config.yaml"
    text = config.read_text()
    assert all(f"{key}:" in text for key in ("benchmark_root", "bddl_files", "init_states", "datasets", "assets"))


@pytest.mark.slow          # building a LIBERO scene takes 15-35 s here
@needs_libero
def test_one_task_from_init_state_zero():
    bench = LiberoBenchmark()
    tasks = bench.task_names()
    assert len(tasks) == 10
    env = bench.make_env("put_the_bowl_on_the_stove")
    try:
        first, info = env.reset(seed=0, options={"init_state": 0})
        assert info == {"instruction": "put the bowl on the stove", "task": "put_the_bowl_on_the_stove",
                        "success": False}
        assert first["image"].shape == (128, 128, 3) and first["image"].dtype == np.uint8
        assert first["image"].mean() > 40 and first["image"].std() > 10, "blank frame"
        assert first["state"].shape == (STATE_DIM,) and np.all(np.isfinite(first["state"]))
        # Upright: the floor (bottom rows) is brighter than the wall behind the robot (top rows).
        assert first["image"][-16:].mean() > first["image"][:16].mean()
        obs, _, terminated, truncated, _ = env.step(np.array([0.5, 0, 0, 0, 0, 0, -1], np.float32))
        assert not terminated and not truncated and obs["state"][0] != first["state"][0]
        again, _ = env.reset(seed=0, options={"init_state": 0})
        assert again["image"].tobytes() == first["image"].tobytes()
    finally:
        env.close()


def test_registry_names_every_suite_without_importing_libero():
    from gift_core.sim.registry import get_benchmark

    default = get_benchmark("libero")
    assert (default.name, default.suite, default.max_episode_steps) == ("libero", "libero_goal", 300)
    for suite, steps in libero.SUITES.items():
        bench = get_benchmark(suite)
        assert (bench.name, bench.suite, bench.max_episode_steps) == (suite, suite, steps)


def test_a_suite_is_a_benchmark_name_in_params(tmp_path):
    from pathlib import Path

    import yaml

    from gift_core.config import deep_merge, load_params

    params = yaml.safe_load(Path("params.yaml").read_text())
    params["benchmarks"] = {"libero_10": {"task_families": ["some_task"], "demos": {"episodes_per_task": 2},
                                         "settings": ["visual_matching"], "pretrain": {}, "finetune": {}}}
    params = deep_merge(params, {"evaluate": {"benchmarks": ["libero_10"]},
                                 "ablations": {"benchmark": "libero_10", "goal_sources": []},
                                 "goal_quality": {"benchmark": "libero_10"}})
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    assert list(load_params(path, None).benchmarks) == ["libero_10"]
