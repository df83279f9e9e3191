"""GIFT on lerobot's real PI05Policy and PI0Policy, built tiny and offline (lerobot_policy_gift.tiny_pi, .paligemma).

The bases are lerobot's own classes at a tiny size (the swap of lerobot 0.6.1 internals in tiny_pi); the demos
are written by the project's make_dataset code (record_demos + write_dataset). Needs lerobot >= 0.6."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import lerobot
from packaging.version import Version

if Version(lerobot.__version__) < Version("0.6"):
    pytest.skip(f"π0 / π0.5 run on stock transformers from lerobot 0.6 on; this is lerobot {lerobot.__version__}",
                allow_module_level=True)

import torch  # noqa: E402
from safetensors.torch import load_file, save_file  # noqa: E402

from gift_core.policies import load_policy  # noqa: E402
from gift_core.policies.lerobot_family import LeRobotVLA, build_base, convert_to_gift  # noqa: E402
from lerobot_helpers import (actions, check_round_trip, check_tabletop_rollouts,  # noqa: E402
                             check_training_goal_and_checkpointing, check_zeroconv_start, tabletop_scene,
                             trained_looking, training_batch, vision_calls, write_pick_dataset)

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parent.parent
PALIGEMMA = "model.paligemma_with_expert.paligemma.model"
# π0 shares the goal pathway's code with π0.5: the tests of what differs between them run on both
pi05_only = pytest.mark.parametrize("family", ["pi05"], scope="module")


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    return write_pick_dataset(tmp_path_factory.mktemp("lerobot-pi") / "tabletop")


@pytest.fixture(scope="module", params=["pi05", "pi0"])
def family(request):
    return request.param


@pytest.fixture(scope="module")
def built(dataset_root):
    """(family, "base" | "gift") -> its folder, each built once per module. A dict, not module-scoped fixtures of
    `family`: a pytest-xdist worker gets the two families' tests in any order, and pytest then served a test of
    one family the other family's cached base."""
    folders = {}

    def folder(family: str, kind: str) -> Path:
        if (family, kind) not in folders:
            if kind == "base":
                torch.manual_seed(0)
                base = build_base(family, "scratch", dataset_root, dataset_root.parent / f"tokenizer-{family}")
                folders[family, kind] = base.save_pretrained(dataset_root.parent / f"base-{family}")
            else:
                folders[family, kind] = dataset_root.parent / f"gift-{family}"
                convert_to_gift(folder(family, "base"), folders[family, kind])
        return folders[family, kind]
    return folder


@pytest.fixture
def base_dir(built, family):
    return built(family, "base")


@pytest.fixture
def gift_dir(built, family):
    return built(family, "gift")


@pytest.fixture(scope="module")
def scene():
    return tabletop_scene()




def test_the_real_classes_at_tiny_size(base_dir, gift_dir, family):
    base, gift = load_policy(base_dir), load_policy(gift_dir)
    assert type(base.module).__name__ == {"pi05": "PI05Policy", "pi0": "PI0Policy"}[family]
    assert type(gift.module).__name__ == {"pi05": "GiftPI05Policy", "pi0": "GiftPI0Policy"}[family]
    assert sum(p.numel() for p in base.parameters()) < 6e6
    assert (gift_dir / "tiny_backbone.json").exists()


def test_the_tiny_build_is_pinned_to_its_lerobot(monkeypatch):
    from lerobot_policy_gift import tiny_pi

    monkeypatch.setattr(lerobot, "__version__", "0.7.0")
    with pytest.raises(RuntimeError, match="patches lerobot 0.6.1 internals"):
        with tiny_pi.tiny_backbone("pi05"):
            pass


def test_gift_acts_bit_identically_to_its_base_with_zeroconv_at_zero(base_dir, gift_dir, scene):
    check_zeroconv_start(base_dir, gift_dir, scene)


@pi05_only
def test_goal_image_is_encoded_once_per_episode(gift_dir, base_dir, scene, family):
    def vision(module):
        return module.model.get_submodule(PALIGEMMA.removeprefix("model.") + ".vision_tower")

    obs, instruction, goal = scene   # 3 chunks of 4 executed steps, and the goal once
    assert vision_calls(base_dir, vision, obs, instruction, None) == 3
    assert vision_calls(gift_dir, vision, obs, instruction, goal) == 3 + 1


def test_training_goal_is_the_episodes_last_frame_and_survives_checkpointing(gift_dir, dataset_root):
    # lerobot's own gradient checkpointing: embed_image re-runs in backward
    batch = check_training_goal_and_checkpointing(gift_dir, dataset_root, lambda m: m.model.gradient_checkpointing_enable())
    assert batch["observation.state"].ndim == 2          # the GIFT frame step: frame t of the state


@pi05_only
def test_processors_without_the_frame_step_fail_loudly(gift_dir, base_dir, dataset_root, family):
    policy = LeRobotVLA.from_pretrained(gift_dir)
    policy.preprocessor = LeRobotVLA.from_pretrained(base_dir).preprocessor   # a base's: no GIFT frame step
    with pytest.raises(ValueError, match="lack the GIFT frame step"):
        policy.compute_loss(training_batch(policy, dataset_root), torch.Generator().manual_seed(0))


EXPERT = {"pi05": ("gemma_expert.model.", "action_in_proj.", "action_out_proj.", "time_mlp_in.", "time_mlp_out."),
          "pi0": ("gemma_expert.model.", "state_proj.", "action_in_proj.", "action_out_proj.", "action_time_mlp_in.",
                  "action_time_mlp_out.")}


@pytest.mark.parametrize("lora_rank", [0, 4])
def test_exactly_the_gift_parameters_are_trainable(base_dir, family, lora_rank):
    policy = convert_to_gift(base_dir, lora_rank=lora_rank)
    expert = tuple(("model.paligemma_with_expert." if m.startswith("gemma") else "model.") + m for m in EXPERT[family])
    trainable = {n for n, p in policy.module.named_parameters() if p.requires_grad}
    gift = {n for n in trainable if n.startswith("model.gift.")}
    lora = {n for n in trainable if "lora_" in n}
    assert gift == {f"model.gift.{m}" for m in ("zero_conv.weight", "zero_conv.bias", "proj_g.linear.weight",
                                                  "proj_g.linear.bias")}
    assert trainable - gift - lora == {n for n, _ in policy.module.named_parameters() if n.startswith(expert)}
    assert not any(".lm_head." in n for n in trainable)        # the expert's unused vocabulary head stays frozen
    assert bool(lora) == bool(lora_rank)
    assert lora and all(n.startswith(f"{PALIGEMMA}.language_model.") and ("q_proj" in n or "v_proj" in n)
                        for n in lora) or not lora_rank
    assert sum(len(g) for g in policy.gift_parameter_groups().values()) == len(trainable)


@pytest.mark.slow
@pi05_only
def test_a_bf16_policy_resets_and_acts(dataset_root, scene, family, tmp_path):
    """~12 s. lerobot's dtype=bfloat16 (the GPU recipe): the goal path takes the projector's dtype (float32 in lerobot's
    layout), reset with a CPU goal and act work."""
    torch.manual_seed(0)
    base = build_base(family, "scratch", dataset_root, tmp_path / "tokenizer", {"dtype": "bfloat16"})
    gift = trained_looking(convert_to_gift(base.save_pretrained(tmp_path / "base")))
    model = gift.module.model
    assert model.paligemma_with_expert.gemma_expert.model.layers[0].mlp.up_proj.weight.dtype == torch.bfloat16
    assert model.gift.zero_conv.weight.dtype == model.gift.proj_g.linear.weight.dtype
    obs, instruction, goal = scene
    assert np.isfinite(actions(gift, obs, instruction, goal, steps=4)).all()


@pi05_only
def test_lora_on_the_action_expert_trains_in_place_of_its_weights(base_dir, family):
    policy = convert_to_gift(base_dir, lora_rank=4, lora_home="action_expert", lora_targets=["q_proj", "down_proj"])
    expert = "model.paligemma_with_expert.gemma_expert.model."
    trainable = {n for n, p in policy.module.named_parameters() if p.requires_grad}
    lora = {n for n in trainable if "lora_" in n}
    assert lora and all(n.startswith(expert) and (".q_proj." in n or ".down_proj." in n) for n in lora)
    assert not {n for n in trainable - lora if n.startswith(expert)}           # the expert's own weights: frozen
    assert {n for n in trainable if n.startswith(("model.action_", "model.time_mlp_"))}   # its projections train
    assert sum(len(g) for g in policy.gift_parameter_groups().values()) == len(trainable)
    with pytest.raises(ValueError, match="lora_home must be one of"):
        convert_to_gift(base_dir, lora_rank=4, lora_home="expert")


def lora_count(module: torch.nn.Module, targets, rank: int) -> int:
    """What LoRA of `rank` adds to the Linear layers named `targets` of `module`: rank x (in + out) each."""
    return sum(rank * (m.in_features + m.out_features) for name, m in module.named_modules()
               if name.rsplit(".", 1)[-1] in targets and isinstance(m, torch.nn.Linear))


def test_the_paper_profile_trains_pi05_through_lora_on_its_action_expert(tmp_path):
    """Full-size π0.5 (lerobot's default config, meta device: no weights, seconds) with the paper profile's
    finetune.lora: trainable = LoRA on the expert + Proj_g + ZeroConv + the expert's projections (its own weights
    frozen), and LoRA adds exactly rank x (in + out) per wrapped layer."""
    from gift_core.config import load_params
    from gift_core.policies.lerobot_family import build_full_size

    lora = load_params(REPO / "params.yaml", "paper").finetune.lora["pi05"]
    assert lora.home == "action_expert"
    base = build_full_size("pi05", tmp_path, gift=False)
    policy = build_full_size("pi05", tmp_path, **lora.gift_fields())
    groups = {k: sum(p.numel() for p in g) for k, g in policy.gift_parameter_groups().items()}
    trainable = sum(p.numel() for p in policy.parameters() if p.requires_grad)
    assert sum(groups.values()) == trainable
    expert = base.model.paligemma_with_expert.gemma_expert.model
    assert groups["lora"] == lora_count(expert, lora.targets, lora.rank)
    projections = ("action_in_proj", "action_out_proj", "time_mlp_in", "time_mlp_out")
    assert groups["action_expert"] == sum(p.numel() for m in projections for p in getattr(base.model, m).parameters())
    assert groups["proj_g"] == sum(p.numel() for p in base.model.paligemma_with_expert.paligemma.model
                                   .multi_modal_projector.parameters())
    added = sum(p.numel() for p in policy.parameters()) - sum(p.numel() for p in base.parameters())
    assert added == groups["proj_g"] + groups["injection"] + groups["lora"]
    assert 4.0e9 < sum(p.numel() for p in base.parameters()) < 4.3e9 and 15e6 < trainable < 30e6


@pi05_only
def test_finetune_lerobot_takes_the_lora_of_its_backbone(base_dir, dataset_root, family, tmp_path):
    """train.finetune_lerobot(lora=finetune.lora[backbone].gift_fields()): the fine-tuned GIFT checkpoint carries
    the LoRA (config and weights), and the expert's own weights are those of the base."""
    from gift_core.config import GiftLoraParams, TrainParams, VariantParams
    from gift_core.train import finetune_lerobot

    lora = GiftLoraParams(rank=2, alpha=2, home="action_expert", targets=["q_proj", "v_proj"])
    params = TrainParams(epochs=1, steps=1, batch_size=2, lr=1e-3)
    finetune_lerobot(base_dir, VariantParams(), dataset_root, [0], params, tmp_path / "tuned", progress=False,
                     lora=lora.gift_fields())
    tuned = LeRobotVLA.from_pretrained(tmp_path / "tuned")
    assert (tuned.config.lora_rank, tuned.config.lora_home) == (2, "action_expert")
    weights, base = load_file(tmp_path / "tuned" / "model.safetensors"), load_file(base_dir / "model.safetensors")
    assert any("gemma_expert" in k and "lora_B" in k and v.abs().sum() > 0 for k, v in weights.items())
    key = "paligemma_with_expert.gemma_expert.model.layers.0.self_attn.q_proj.weight"
    assert torch.equal(weights[f"model.{key.replace('q_proj.', 'q_proj.base_layer.')}"], base[f"model.{key}"])


def test_save_load_round_trip_and_loud_failures(base_dir, gift_dir, scene, tmp_path):
    saved = check_round_trip(gift_dir, scene, tmp_path / "saved")

    projector = f"{PALIGEMMA}.multi_modal_projector.linear.weight"
    for directory in (saved, LeRobotVLA.from_pretrained(base_dir).save_pretrained(tmp_path / "base")):
        weights = load_file(directory / "model.safetensors")
        for broken, message in ((lambda w: w.pop(projector), "Missing key"),
                                (lambda w: w.update({projector: torch.zeros(3, 3)}), "size mismatch")):
            damaged = dict(weights)
            broken(damaged)
            save_file(damaged, str(directory / "model.safetensors"))
            with pytest.raises(RuntimeError, match=message):   # lerobot's π loader only prints these
                LeRobotVLA.from_pretrained(directory)


@pi05_only
def test_gift_and_base_rollouts_in_the_tabletop(base_dir, gift_dir, scene, family):
    check_tabletop_rollouts(base_dir, gift_dir, scene[2])


@pi05_only
def test_gift_convert_command_and_the_backbone_names(base_dir, family, tmp_path):
    from typer.testing import CliRunner

    from gift_core.config import deep_merge, read_yaml, validate_params
    from tasks.cli import app

    done = CliRunner().invoke(app, ["gift-convert", str(base_dir), str(tmp_path / "gift"), "--lora-rank", "2"])
    assert done.exit_code == 0, done.output
    assert json.loads((tmp_path / "gift" / "config.json").read_text())["type"] == f"gift_{family}"
    assert LeRobotVLA.from_pretrained(tmp_path / "gift").config.lora_rank == 2
    raw = deep_merge(read_yaml(REPO / "params.yaml"), {"backbones": [family], "ablations": {"backbone": family},
                                                       "goal_quality": {"backbone": family},
                                                       "backbone_init": {family: "lerobot/pi05_base"}})
    assert validate_params(raw).backbones == [family]


@pytest.mark.slow
@pi05_only
def test_lerobot_train_trains_gift_pi05_for_two_steps(gift_dir, dataset_root, family, tmp_path):
    """~65 s: lerobot's own training script, finding the plugin by itself (PYTHONPATH = repo root), from a GIFT
    checkpoint written by convert_to_gift (its processors carry the GIFT frame step)."""
    out = tmp_path / "train"
    command = [sys.executable, "-m", "lerobot.scripts.lerobot_train", "--policy.type=gift_pi05",
               f"--policy.pretrained_path={gift_dir}", "--policy.image_resolution=[64,64]", "--policy.chunk_size=8",
               "--policy.n_action_steps=4", "--policy.tokenizer_max_length=48", "--policy.device=cpu",
               "--policy.push_to_hub=false", "--dataset.repo_id=gift/tabletop", f"--dataset.root={dataset_root}",
               "--steps=2", "--batch_size=2", "--num_workers=0", f"--output_dir={out}", "--save_freq=2",
               "--env_eval_freq=0", "--wandb.enable=false"]
    env = {**os.environ, "PYTHONPATH": str(REPO), "HF_HUB_OFFLINE": "1"}
    done = subprocess.run(command, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    trained = LeRobotVLA.from_pretrained(out / "checkpoints" / "last" / "pretrained_model")
    assert trained.is_gift and trained.module.model.gift.zero_conv.weight.abs().sum() > 0
