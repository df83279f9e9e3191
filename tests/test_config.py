import copy
from pathlib import Path

import pytest
import yaml

from gift_core.config import ConfigError, deep_merge, load_params, validate_params

ROOT = Path(__file__).resolve().parent.parent
RAW = yaml.safe_load((ROOT / "params.yaml").read_text())


def test_default_params_validate():
    params = load_params(ROOT / "params.yaml")
    assert params.profile == "embedded"
    assert params.editor.lora.rank == 32 and params.editor.alpha == 0.5


@pytest.mark.parametrize("profile", sorted(p.stem for p in (ROOT / "profiles").glob("*.yaml")))
def test_every_profile_validates(profile):
    assert load_params(ROOT / "params.yaml", profile).profile == profile


def test_paper_profile_is_paper_scale():
    params = load_params(ROOT / "params.yaml", "paper")
    assert params.finetune.batch_size == 256 and params.finetune.lr == 1e-5 and params.finetune.epochs == 1
    assert params.finetune.steps is None   # one epoch, not the embedded step budget
    assert params.editor.steps == 20 and params.editor.base == "black-forest-labs/FLUX.1-Fill-dev"


def test_misspelled_key_is_named():
    raw = copy.deepcopy(RAW)
    raw["editor"]["lora"]["rnak"] = 16
    with pytest.raises(ConfigError, match=r"editor\.lora\.rnak: unknown key"):
        validate_params(raw)


def test_impossible_value_is_named():
    raw = deep_merge(RAW, {"editor": {"alpha": 1.5}, "dataset": {"train_fraction": 1.0}})
    with pytest.raises(ConfigError) as error:
        validate_params(raw)
    assert "editor.alpha" in str(error.value) and "dataset.train_fraction" in str(error.value)


def test_unknown_variant_reference_is_named():
    raw = deep_merge(RAW, {"finetune": {"variants": ["gift", "gfit"]}})
    with pytest.raises(ConfigError, match=r"finetune\.variants: unknown variant\(s\) \['gfit'\]"):
        validate_params(raw)


def test_extra_goal_sources_may_not_repeat_an_evaluated_source():
    for clash in ({"evaluate": {"extra_goal_sources": ["gt"]}},
                  {"goal_quality": {"sources": ["degraded", "ours"]}}):
        with pytest.raises(ConfigError, match=r"evaluate\.extra_goal_sources: \['(gt|ours)'\] already evaluated"):
            validate_params(deep_merge(RAW, clash))
    with pytest.raises(ConfigError, match=r"goal_quality\.sources: \['gt'\] already evaluated \(evaluate\.goal_source\)"):
        validate_params(deep_merge(RAW, {"goal_quality": {"sources": ["degraded", "gt"]}}))


def test_the_injection_ablations_and_the_goal_sources_run_on_their_own_benchmarks():
    """The default runs the injection and modality variants where GIFT reads its goal, and compares the goal
    sources where the editor trains (issue #21)."""
    params = validate_params(RAW)
    assert params.ablations.benchmark == "metaworld_goal_hidden"
    assert params.goal_quality.benchmark == "tabletop" not in params.editor.excluded_benchmarks
    assert params.ablations.benchmark in params.editor.excluded_benchmarks


def test_the_ablation_benchmark_compares_gt_and_degraded_goals():
    """Where only the goal image names the target, the goal-source rows are gt and degraded (issue #21, want 2)."""
    params = validate_params(RAW)
    assert params.ablations.goal_sources == ["degraded"]
    assert "degraded" in params.goal_quality.sources   # the same source on the editor's benchmark too


@pytest.mark.parametrize("overlay, message", [
    ({"ablations": {"goal_sources": ["gt"]}}, r"ablations\.goal_sources: \['gt'\] already evaluated"),
    ({"ablations": {"goal_sources": ["ours"]}}, r"ablations\.goal_sources: \['ours'\] already evaluated"),
    ({"ablations": {"benchmark": "tabletop"}}, r"ablations\.goal_sources: \['degraded'\] already evaluated"),
    ({"goals": {"sources": ["gt", "ours", "ours_filtered", "turbo", "susie"]}},
     r"goals\.sources: \['degraded'\] are evaluated but not generated"),
])
def test_an_ablation_goal_source_evaluated_twice_or_never_generated_is_named(overlay, message):
    with pytest.raises(ConfigError, match=message):
        validate_params(deep_merge(RAW, overlay))


def test_an_ablation_goal_source_may_repeat_a_goal_quality_source_on_another_benchmark():
    params = validate_params(deep_merge(RAW, {"ablations": {"benchmark": "tabletop", "setting": "variant_aggregation"}}))
    assert params.ablations.goal_sources == ["degraded"] and "degraded" in params.goal_quality.sources


@pytest.mark.parametrize("overlay, message", [
    ({"evaluate": {"benchmarks": ["tabletop", "metaworld_goal_hidden"]}, "ablations": {"benchmark": "metaworld"}},
     r"ablations\.benchmark: 'metaworld' is not in evaluate\.benchmarks"),
    ({"goal_quality": {"setting": "variant_aggregation", "benchmark": "metaworld"}},
     r"goal_quality\.setting: 'variant_aggregation' is not a setting 'metaworld' is evaluated in"),
    ({"goal_quality": {"backbone": "smolvla"}}, r"goal_quality\.backbone: 'smolvla' is not in backbones"),
    ({"ablations": {"goal_source": ["degraded"]}}, r"ablations\.goal_source: unknown key"),
])
def test_an_ablation_section_off_the_matrix_is_named(overlay, message):
    with pytest.raises(ConfigError, match=message):
        validate_params(deep_merge(RAW, overlay))


def test_unknown_profile_lists_known(tmp_path):
    with pytest.raises(ConfigError, match="known profiles"):
        load_params(ROOT / "params.yaml", "nope")


def test_profiles_replace_the_benchmarks_mapping():
    smoke = load_params(ROOT / "params.yaml", "smoke")
    assert list(smoke.benchmarks) == ["tabletop"]
    assert smoke.editor.lora.rank == 32  # other sections still merge key by key


def test_each_benchmark_names_its_evaluation_settings():
    params = load_params(ROOT / "params.yaml")
    assert params.settings_of("tabletop") == ["visual_matching", "variant_aggregation"]
    assert params.settings_of("metaworld") == ["visual_matching"]
    raw = copy.deepcopy(RAW)
    raw["benchmarks"]["metaworld"]["settings"] = ["visual_match"]
    with pytest.raises(ConfigError, match=r"benchmarks\.metaworld\.settings"):
        validate_params(raw)
    del raw["benchmarks"]["metaworld"]["settings"]
    with pytest.raises(ConfigError, match=r"benchmarks\.metaworld\.settings: required key is missing"):
        validate_params(raw)
    moved = deep_merge(RAW, {"evaluate": {"settings": ["visual_matching"]}})   # where they were before
    with pytest.raises(ConfigError, match=r"evaluate: .*now each benchmark's own \(benchmarks\.<name>\.settings\)"):
        validate_params(moved)


def test_a_benchmark_budget_replaces_only_its_own_keys():
    params = load_params(ROOT / "params.yaml")
    hidden = params.pretrain_of("metaworld_goal_hidden"), params.finetune_of("metaworld_goal_hidden")
    assert hidden[0].epochs == 10 != params.pretrain.epochs and hidden[1].steps == 1500 != params.finetune.steps
    assert hidden[0].model_copy(update={"epochs": params.pretrain.epochs}) == params.pretrain   # nothing else moved
    assert hidden[1].model_copy(update={"steps": params.finetune.steps}) == params.finetune
    assert params.pretrain_of("tabletop") == params.pretrain and params.finetune_of("tabletop") == params.finetune
    assert params.finetune_of("metaworld").steps == 3000 and params.pretrain_of("metaworld").epochs == 5
    raw = copy.deepcopy(RAW)
    raw["benchmarks"]["metaworld_goal_hidden"]["finetune"] = {"stpes": 10}
    with pytest.raises(ConfigError, match=r"benchmarks\.metaworld_goal_hidden\.finetune\.stpes: unknown key"):
        validate_params(raw)


def test_the_editor_trains_on_the_benchmarks_whose_instructions_name_the_goal():
    from tasks.editor import editor_benchmarks

    assert editor_benchmarks(load_params(ROOT / "params.yaml")) == ["tabletop", "metaworld"]
    assert editor_benchmarks(load_params(ROOT / "params.yaml", "goal_hidden")) == ["metaworld_goal_hidden"]
    for excluded, error in ((list(RAW["benchmarks"]), "excludes every benchmark"),
                            (["metaworld_goal_hiden"], r"unknown benchmark\(s\) \['metaworld_goal_hiden'\]")):
        with pytest.raises(ConfigError, match=rf"editor\.excluded_benchmarks: {error}"):
            validate_params(deep_merge(RAW, {"editor": {"excluded_benchmarks": excluded}}))


def test_demo_looks_default_to_the_dataset_setting_and_shares_are_checked():
    raw = copy.deepcopy(RAW)
    raw["benchmarks"]["metaworld"]["demos"].pop("settings", None)
    params = validate_params(raw)
    assert params.demo_settings_of("metaworld") == {params.dataset.setting: 1.0}
    raw["benchmarks"]["metaworld"]["demos"]["settings"] = {"visual_matching": 0.5, "variant_aggregation": 0.25}
    with pytest.raises(ConfigError, match=r"benchmarks\.metaworld\.demos\.settings.*sum to 1"):
        validate_params(raw)


def test_a_recording_key_outside_the_demos_section_names_where_it_moved():
    raw = copy.deepcopy(RAW)
    raw["benchmarks"]["metaworld"]["episodes_per_task"] = raw["benchmarks"]["metaworld"]["demos"].pop("episodes_per_task")
    raw["benchmarks"]["metaworld"]["demo_settings"] = {"visual_matching": 1.0}
    with pytest.raises(ConfigError, match=r"benchmarks\.metaworld: .*episodes_per_task -> demos\.episodes_per_task, "
                                          r"demo_settings -> demos\.settings"):
        validate_params(raw)


def test_a_benchmark_writes_out_its_budget_keys_which_dvc_tracks():
    raw = copy.deepcopy(RAW)
    del raw["benchmarks"]["tabletop"]["finetune"]
    with pytest.raises(ConfigError, match=r"benchmarks\.tabletop: .*missing finetune: write `finetune: \{\}`"):
        validate_params(raw)


def test_validation_seeds_are_apart_from_the_evaluation_seeds():
    params = load_params(ROOT / "params.yaml")
    assert params.seed_offset_of("evaluation") == params.evaluate.seed_offset
    assert params.seed_offset_of("validation") == params.evaluate.validation_seed_offset != params.evaluate.seed_offset
    with pytest.raises(ValueError, match="unknown seed range"):
        params.seed_offset_of("test")
    raw = deep_merge(RAW, {"evaluate": {"validation_seed_offset": RAW["evaluate"]["seed_offset"] + 1}})
    with pytest.raises(ConfigError, match=r"evaluate\.validation_seed_offset: .*overlap"):
        validate_params(raw)


def test_extra_training_seeds_are_new_distinct_seeds_of_gift_and_its_twin():
    params = validate_params(deep_merge(RAW, {"extra_training_seeds": [1, 2]}))
    assert params.extra_training_seeds == [1, 2]
    assert (params.training_seed_of(None), params.training_seed_of(2)) == (RAW["seed"], 2)
    with pytest.raises(ValueError, match=r"training seed 3 is not in extra_training_seeds \[1, 2\]"):
        params.training_seed_of(3)
    for seeds in ([RAW["seed"]], [1, 1], [-1]):
        with pytest.raises(ConfigError, match=r"extra_training_seeds: .*distinct seeds >= 0 other than seed"):
            validate_params(deep_merge(RAW, {"extra_training_seeds": seeds}))
    no_twin = deep_merge(RAW, {"extra_training_seeds": [1], "finetune": {"variants": ["gift"]}})
    with pytest.raises(ConfigError, match=r"extra_training_seeds: .*add \['baseline'\]"):
        validate_params(no_twin)


def test_benchmark_names_are_checked():
    raw = deep_merge(RAW, {"benchmarks": {"tabletop": RAW["benchmarks"]["tabletop"], "simpler": {
        "task_families": ["x"], "demos": {"episodes_per_task": 2}, "settings": ["visual_matching"], "pretrain": {},
        "finetune": {}}}})
    with pytest.raises(ConfigError, match=r"benchmarks: unknown benchmark\(s\) \['simpler'\]"):
        validate_params(raw)


def test_tabletop_task_families_are_checked():
    raw = deep_merge(RAW, {})
    raw["benchmarks"]["tabletop"]["task_families"] = ["pick", "place_at_goal"]
    assert validate_params(raw).benchmarks["tabletop"].task_families == ["pick", "place_at_goal"]
    raw["benchmarks"]["tabletop"]["task_families"] = ["pick", "place_at_gaol"]
    with pytest.raises(ConfigError, match=r"benchmarks\.tabletop\.task_families: .*\['place_at_gaol'\]"):
        validate_params(raw)


def test_every_stage_in_dvc_yaml_resolves_to_a_function():
    from tasks.cli import STAGES, stage_function

    dvc = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    named = set()
    for stage in dvc["stages"].values():
        command = stage.get("cmd") or stage["do"]["cmd"]
        named.add(command.split("run-stage")[1].split()[0])
    assert named <= set(STAGES), named - set(STAGES)
    for name in STAGES:
        assert callable(stage_function(name))


@pytest.mark.parametrize("overlay, key", [
    ({"backbones": ["mini-typo"]}, "backbones"),
    ({"benchmarks": {**RAW["benchmarks"], "tabletop": {**RAW["benchmarks"]["tabletop"], "settings": ["visual_match"]}}},
     "benchmarks.tabletop.settings"),
    ({"dataset": {"setting": "variant_agregation"}}, "dataset.setting"),
    ({"ablations": {"setting": "vm"}}, "ablations.setting"),
    ({"variants": {"film": {"injection": "flim"}}}, "variants.film.injection"),
    ({"goals": {"sources": ["gt", "ours", "turbo", "susie", "degraded", "oracle"]}}, "goals.sources"),
    ({"evaluate": {"goal_source": "oracle"}}, "evaluate.goal_source"),
    ({"goals": {"degraded": "smudge"}}, "goals.degraded"),
    ({"videos": {"goal_source_tasks": ["move_far"]}}, "videos.goal_source_tasks"),
])
def test_every_name_is_checked_against_its_registry(overlay, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.") + r".*unknown"):
        validate_params(deep_merge(RAW, overlay))


def test_vocabularies_are_the_registries():
    from gift_core.editor.sources import SOURCES
    from gift_core.injection import INJECTIONS
    from gift_core.policies import BACKBONES
    from gift_core.sim.base import SETTINGS
    from gift_core.config import registered_names

    assert registered_names("backbone") is BACKBONES and registered_names("goal source") is SOURCES
    assert registered_names("injection") is INJECTIONS and registered_names("setting") is SETTINGS


@pytest.mark.parametrize("knob", [("finetune", "schedule"), ("encoders",)])
def test_knobs_no_code_reads_are_gone(knob):
    raw = copy.deepcopy(RAW)
    raw.setdefault(knob[0], {})
    if len(knob) == 2:
        raw[knob[0]][knob[1]] = "constant"
    with pytest.raises(ConfigError, match=".".join(knob).replace(".", r"\.") + ": unknown key"):
        validate_params(raw)


def test_editor_effective_batch_is_reached_by_accumulation():
    paper = load_params(ROOT / "params.yaml", "paper").editor.lora
    assert paper.effective_batch == 144 and paper.batch_size == 6
    assert [paper.accumulation(n) for n in (1, 4, 24)] == [24, 6, 1]   # the paper: 6 per device x 4 GPUs x 6
    with pytest.raises(ValueError, match="not a multiple of batch_size 6 x 5"):
        paper.accumulation(5)
    raw = deep_merge(RAW, {"editor": {"lora": {"batch_size": 5, "effective_batch": 144}}})
    with pytest.raises(ConfigError, match=r"editor\.lora.*effective_batch 144 is not a multiple"):
        validate_params(raw)


def test_training_precision_is_validated():
    with pytest.raises(ConfigError, match=r"finetune\.precision"):
        validate_params(deep_merge(RAW, {"finetune": {"precision": "bf16"}}))


def test_lerobot_lora_is_validated_and_the_paper_profile_sets_pi05s():
    lora = load_params(ROOT / "params.yaml", "paper").finetune.lora["pi05"]
    assert (lora.rank, lora.home, lora.gift_fields()["lora_rank"]) == (32, "action_expert", 32)
    assert load_params(ROOT / "params.yaml").finetune.lora == {}
    spec = {"rank": 4, "alpha": 4, "targets": ["q_proj"]}
    for overlay, message in (({"pi05": {**spec, "home": "expert"}}, r"finetune\.lora\.pi05\.home"),
                             ({"pi05": {**spec, "rnak": 4}}, r"finetune\.lora\.pi05\.rnak: unknown key"),
                             ({"mini-cogact": spec}, "'mini-cogact' is not a lerobot backbone"),
                             ({"pi05": spec}, "'pi05' is not a lerobot backbone")):   # pi05 not in backbones
        with pytest.raises(ConfigError, match=message):
            validate_params(deep_merge(RAW, {"finetune": {"lora": overlay}}))


def test_the_videos_goal_dependent_tasks_need_not_be_in_the_goal_quality_benchmark():
    """Moving the goal-quality tables to another benchmark keeps the default videos.goal_source_tasks valid
    (they are not filmed there); a name that no benchmark knows still fails."""
    raw = deep_merge(RAW, {"goal_quality": {"benchmark": "metaworld"}})
    assert validate_params(raw).videos.goal_source_tasks == ["move_near", "stack"]
    raw["videos"]["goal_source_tasks"] = ["stakc"]
    with pytest.raises(ConfigError, match=r"videos\.goal_source_tasks: unknown task\(s\) \['stakc'\]"):
        validate_params(raw)


def a_clone_with_profiles(tmp_path: Path) -> Path:
    """params.yaml and profiles/ of this checkout, nothing else."""
    (tmp_path / "profiles").mkdir()
    (tmp_path / "params.yaml").write_text((ROOT / "params.yaml").read_text())
    for profile in (ROOT / "profiles").glob("*.yaml"):
        (tmp_path / "profiles" / profile.name).write_text(profile.read_text())
    return tmp_path


def test_a_pipeline_refuses_a_profile_dvc_would_not_see(tmp_path, monkeypatch):
    """DVC runs the stages with params.yaml: `gift pipeline --profile NAME` (or $GIFT_PROFILE) on a params.yaml
    without it would run the default params under the profile's name, so it refuses and names use-profile."""
    from typer.testing import CliRunner

    from flows.pipelines import run_stages
    from tasks.cli import app

    monkeypatch.chdir(a_clone_with_profiles(tmp_path))
    monkeypatch.delenv("GIFT_PROFILE", raising=False)
    refused = CliRunner().invoke(app, ["pipeline", "--profile", "smoke"])
    assert refused.exit_code == 2, refused.output
    assert "gift use-profile smoke" in refused.output
    with pytest.raises(ConfigError, match="use-profile smoke"):   # the flows (deployment runs) refuse too
        run_stages(None, "smoke")
    monkeypatch.setenv("GIFT_PROFILE", "smoke")
    with pytest.raises(ConfigError, match="use-profile smoke"):
        run_stages(None, None)


def test_a_pipeline_accepts_a_profile_once_params_yaml_holds_it(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from gift_core.config import require_applied
    from tasks.cli import app

    monkeypatch.chdir(a_clone_with_profiles(tmp_path))
    with pytest.raises(ConfigError, match="not merged into"):
        require_applied("goal_hidden", tmp_path / "params.yaml")
    assert CliRunner().invoke(app, ["use-profile", "goal_hidden"]).exit_code == 0
    require_applied("goal_hidden", tmp_path / "params.yaml")
    with pytest.raises(ConfigError, match="use-profile smoke"):   # another profile is still refused
        require_applied("smoke", tmp_path / "params.yaml")


def test_goal_scopes_name_the_episodes_each_goal_source_is_evaluated_on():
    params = validate_params(RAW)
    everywhere = [("tabletop", ["visual_matching", "variant_aggregation"]), ("metaworld", ["visual_matching"]),
                  ("metaworld_goal_hidden", ["visual_matching"])]
    assert params.goal_scopes("gt", 42) == params.goal_scopes("ours", 42) == everywhere
    assert params.goal_scopes("ours", 22) == params.goal_scopes("susie", 42) == [("tabletop", ["visual_matching"])]
    assert params.goal_scopes("degraded", 42) == [("tabletop", ["visual_matching"]),
                                                 ("metaworld_goal_hidden", ["visual_matching"])]
    same = validate_params(deep_merge(RAW, {"ablations": {"benchmark": "tabletop"},
                                            "goal_quality": {"sources": ["susie"]}}))
    assert same.goal_scopes("degraded", 42) == [("tabletop", ["visual_matching"])]   # once
