"""Feature cache and training: cached F_t / F_g, pretraining learns, fine-tuning touches only the GIFT
groups, and an interrupted run resumes to exactly the weights of an uninterrupted one."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from gift_core.config import TrainParams, VariantParams
from gift_core.encoders import encode_images
from gift_core.features import encode_episodes, load_features, save_features
from gift_core.policies import load_policy
from gift_core.train import FrameDataset, checkpoint_dir, checkpoints, finetune, pretrain
from policy_data import SMALL, constructed_episodes, random_inputs

GIFT = VariantParams(goal=True)
BASELINE = VariantParams(goal=False)


@pytest.fixture(scope="module")
def data():
    episodes = constructed_episodes(n=4, length=12)
    return episodes, encode_episodes(episodes)


@pytest.fixture(scope="module")
def base_dir(data, tmp_path_factory):
    directory = tmp_path_factory.mktemp("base")
    result = pretrain("mini-cogact", *data, TrainParams(epochs=3, batch_size=8, lr=1e-3), directory,
                      policy_fields={k: v for k, v in SMALL.items() if k != "state_dim"}, progress=False)
    assert result.finished
    return directory


def test_feature_cache_round_trip_and_goal_frames(data, tmp_path):
    episodes, cache = data
    save_features(cache, tmp_path)
    loaded = load_features(tmp_path)
    assert torch.equal(loaded.image_features, cache.image_features)
    assert loaded.image_features.dtype == torch.float16
    assert loaded.instructions == sorted({e.instruction for e in episodes})
    # F_g of every frame of episode 2 is the cached features of that episode's last frame
    dataset = FrameDataset(episodes, loaded, chunk_size=4)
    frames = range(int(cache.episode_starts[2]), int(cache.episode_starts[2] + cache.episode_lengths[2]))
    assert {int(dataset.goal_index[i]) for i in frames} == {cache.goal_frame(2)}
    fresh = encode_images(episodes[2].goal_image[None])[0]
    assert torch.allclose(loaded.image_features[cache.goal_frame(2)].float(), fresh, atol=1e-2, rtol=1e-2)


def test_feature_cache_rejects_other_episodes(data):
    episodes, cache = data
    with pytest.raises(ValueError, match="does not match"):
        cache.check_matches(episodes[:3])


def test_action_chunks_pad_with_the_final_action(data):
    actions = data[0][0].actions
    chunks = FrameDataset.action_chunks(actions, 4)
    assert torch.equal(chunks[0], torch.from_numpy(actions[:4]))
    assert torch.equal(chunks[-1], torch.from_numpy(actions[-1:]).expand(4, -1))


def test_pretraining_lowers_the_loss(base_dir):
    losses = json.loads((base_dir / "train_log.json").read_text())["losses"]
    assert sum(losses[-3:]) / 3 < sum(losses[:3]) / 3
    assert not checkpoint_dir(base_dir).exists()   # checkpoints are removed once the run finishes


@pytest.mark.parametrize("variant", [GIFT, BASELINE])
def test_finetune_changes_only_the_gift_groups(variant, data, base_dir, tmp_path):
    params = TrainParams(epochs=1, batch_size=8, lr=1e-3)
    result = finetune(base_dir, variant, *data, params, tmp_path, progress=False)
    assert result.finished and result.steps == 6
    base, tuned = load_file(base_dir / "model.safetensors"), load_file(tmp_path / "model.safetensors")
    changed = {name for name in tuned if name not in base or not torch.equal(base[name], tuned[name])}
    assert any(name.startswith("action_head.") for name in changed)
    allowed = ("action_head.", "injector.") if variant.goal else ("action_head.",)
    assert all(name.startswith(allowed) for name in changed)
    assert load_policy(tmp_path).config.goal == variant.goal


def test_a_step_budget_replaces_the_epochs(data, base_dir, tmp_path):
    result = finetune(base_dir, GIFT, *data, TrainParams(epochs=1, batch_size=8, lr=1e-3, steps=9), tmp_path,
                      progress=False)
    assert result.finished and result.steps == result.total_steps == 9 and result.steps_per_epoch == 6


def test_interrupted_finetune_resumes_to_the_same_weights(data, base_dir, tmp_path):
    params = TrainParams(epochs=2, batch_size=8, lr=1e-3, checkpoint_every=100)
    finetune(base_dir, GIFT, *data, params, tmp_path / "straight", seed=3, progress=False)

    stopped = finetune(base_dir, GIFT, *data, params, tmp_path / "resumed", seed=3, stop_after=4, progress=False)
    assert not stopped.finished and stopped.steps == 4
    assert [p.name for p in checkpoints(checkpoint_dir(tmp_path / "resumed"))] == ["checkpoint-4"]
    assert not (tmp_path / "resumed" / "model.safetensors").exists()
    shutil.rmtree(tmp_path / "resumed")   # what `dvc repro` does to a stage's outputs before rerunning it
    resumed = finetune(base_dir, GIFT, *data, params, tmp_path / "resumed", seed=3, progress=False)
    assert resumed.finished and resumed.steps == 12 and len(resumed.losses) == 8
    assert not checkpoint_dir(tmp_path / "resumed").exists()

    straight = load_file(tmp_path / "straight" / "model.safetensors")
    again = load_file(tmp_path / "resumed" / "model.safetensors")
    assert straight.keys() == again.keys()
    assert all(torch.equal(straight[name], again[name]) for name in straight)
    assert torch.count_nonzero(straight["injector.zero_conv.weight"]) > 0



@pytest.fixture(scope="module")
def bf16_base_dir(data, tmp_path_factory):
    directory = tmp_path_factory.mktemp("bf16-base")
    params = TrainParams(epochs=3, batch_size=8, lr=1e-3, precision="bfloat16")
    assert pretrain("mini-cogact", *data, params, directory, policy_fields={k: v for k, v in SMALL.items()
                                                                            if k != "state_dim"}, progress=False).finished
    return directory


def test_bf16_training_lowers_the_loss_and_saves_float32_weights(bf16_base_dir):
    losses = json.loads((bf16_base_dir / "train_log.json").read_text())["losses"]
    assert sum(losses[-3:]) / 3 < sum(losses[:3]) / 3
    assert {t.dtype for t in load_file(bf16_base_dir / "model.safetensors").values()} == {torch.float32}


def test_a_fresh_gift_policy_of_a_bf16_base_acts_exactly_as_its_base(bf16_base_dir):
    base = load_policy(bf16_base_dir)
    gift = base.with_goal_injection()
    inputs = random_inputs(batch=3)
    goal_free = {k: v for k, v in inputs.items() if k != "f_g"}
    actions = [policy.predict_chunk(**batch, generator=torch.Generator().manual_seed(1))
               for policy, batch in ((base, goal_free), (gift, inputs))]
    assert torch.equal(*actions)


def test_a_checkpoint_of_another_run_is_not_resumed(data, base_dir, tmp_path):
    """Killed, then rerun with another learning rate (or seed, data, base): the old checkpoint is dropped."""
    params = TrainParams(epochs=2, batch_size=8, lr=1e-3, checkpoint_every=100)
    finetune(base_dir, GIFT, *data, params, tmp_path / "run", seed=3, stop_after=4, progress=False)
    for changed, seed in ((params.model_copy(update={"lr": 2e-3}), 3), (params, 4)):
        finetune(base_dir, GIFT, *data, params, tmp_path / "run", seed=3, stop_after=4, progress=False)
        again = finetune(base_dir, GIFT, *data, changed, tmp_path / "run", seed=seed, progress=False)
        assert again.finished and len(again.losses) == 12


def test_auto_precision_is_resolved_on_this_machine_and_logged(data, tmp_path):
    from gift_core.hardware import resolve_precision

    params = TrainParams(epochs=1, batch_size=8, lr=1e-3, precision="auto")
    result = pretrain("mini-cogact", *data, params, tmp_path, progress=False,
                      policy_fields={k: v for k, v in SMALL.items() if k != "state_dim"})
    assert result.precision == resolve_precision("auto") != "auto"
    assert json.loads((tmp_path / "train_log.json").read_text())["precision"] == result.precision


# One cross-attention fine-tune in a fresh process (torch's global generator starts at a random seed there).
FINETUNE_IN_A_PROCESS = """
import sys
from gift_core.config import TrainParams, VariantParams
from gift_core.features import encode_episodes
from gift_core.train import finetune
from policy_data import constructed_episodes

episodes = constructed_episodes(n=4, length=12)
finetune(sys.argv[1], VariantParams(injection="cross_attn"), episodes, encode_episodes(episodes),
         TrainParams(epochs=1, batch_size=8, lr=1e-3), sys.argv[2], seed=5, progress=False)
"""


@pytest.mark.slow   # two processes that import torch and the encoders: about 20 s here
def test_a_finetune_gives_the_same_weights_in_two_processes(base_dir, tmp_path):
    """The cross-attention injector has a standard (random) init: unseeded, two runs gave in_proj_weight sums
    of -8.17 and 0.016 (issue #23), so its ablation row was not reproducible."""
    tests = Path(__file__).resolve().parent
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tests.parent), str(tests)])}
    for run in ("first", "second"):
        subprocess.run([sys.executable, "-c", FINETUNE_IN_A_PROCESS, str(base_dir), str(tmp_path / run)],
                       env=env, check=True, timeout=300)
    first, second = (load_file(tmp_path / run / "model.safetensors") for run in ("first", "second"))
    injector = [name for name in first if name.startswith("injector.") and "in_proj_weight" in name]
    assert injector, sorted(first)
    assert first.keys() == second.keys()
    assert [name for name in first if not torch.equal(first[name], second[name])] == []


def test_trunk_lora_starts_as_the_base_and_merges_into_what_it_trained(base_dir):
    """LoRA on the trunk keeps the base at step 0; merged, an eval-mode policy acts as the trained LoRA did.
    Unmerged it would not: nn.TransformerEncoderLayer's eval fast path reads the base weights and skips LoRA."""
    base = load_policy(base_dir).eval()
    inputs = random_inputs()
    with torch.no_grad():
        before = base.encode_context(inputs["f_t"], inputs["text"], inputs["state"])
    policy = load_policy(base_dir)
    lora = policy.add_trunk_lora(rank=4)
    assert lora and all(p.requires_grad for p in lora)
    with torch.no_grad():
        assert torch.allclose(policy.eval().encode_context(inputs["f_t"], inputs["text"], inputs["state"]), before)
        for p in lora:
            p.add_(0.1 * torch.randn_like(p))
        trained = policy.train().encode_context(inputs["f_t"], inputs["text"], inputs["state"])
        skipped = policy.eval().encode_context(inputs["f_t"], inputs["text"], inputs["state"])
        merged = policy.merge_trunk_lora().eval().encode_context(inputs["f_t"], inputs["text"], inputs["state"])
    assert not torch.allclose(trained, before, atol=1e-3)
    assert torch.allclose(skipped, before, atol=1e-5)   # the fast path the merge exists for
    assert torch.allclose(merged, trained, atol=1e-4)
    assert not any("lora_" in name for name in policy.state_dict())


def test_fit_trains_parameter_groups_at_their_rates_and_finalizes_before_saving(data, base_dir, tmp_path):
    from gift_core.train import fit

    policy = load_policy(base_dir).with_goal_injection()
    policy.freeze_for_finetune()
    groups = policy.gift_parameter_groups()
    injector = groups["proj_g"] + groups["injection"]
    frozen_head = {k: v.clone() for k, v in policy.action_head.state_dict().items()}
    finalized = []
    result = fit(policy, [{"params": injector, "lr": 1e-2}, {"params": groups["action_head"], "lr": 0.0}],
                 FrameDataset(data[0], data[1], policy.config.chunk_size), epochs=1, steps=3, batch_size=8, lr=1e-3,
                 out_dir=tmp_path / "run", use_goals=True, finalize=lambda p: finalized.append(p) or p)
    assert result.finished and finalized == [policy]
    saved = load_policy(tmp_path / "run")
    assert all(torch.equal(v, saved.action_head.state_dict()[k]) for k, v in frozen_head.items())   # lr 0
    assert saved.injector.zero_conv.weight.abs().sum() > 0   # its group trained
