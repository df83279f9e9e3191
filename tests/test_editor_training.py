"""Editor training: pretraining, the LoRA recipe and its round trip through stock diffusers, SuSIE, paper-scale loading."""

import numpy as np
import pytest
import torch
from diffusers import FluxFillPipeline, StableDiffusionInstructPix2PixPipeline
from peft.utils import get_peft_model_state_dict
from safetensors.torch import load_file

from gift_core.editor.embedded import build_embedded_pipeline, tiny_transformer
from gift_core.editor.lora import lora_config, train_editor_lora
from gift_core.editor.pipeline import LORA_WEIGHT_NAME, GoalEditor, load_pipeline, predict_velocity
from gift_core.editor.pretrain import train_editor_base
from gift_core.editor.susie import SusieEditor, train_susie
from editor_helpers import synthetic_triples, tiny_params

torch.set_num_threads(1)  # on a shared 2-core machine, 2 torch threads ran the editor ~40x slower
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def base_dir(tmp_path_factory):
    """A pretrained (a few steps) embedded editor, saved where FluxFillPipeline.from_pretrained reads it."""
    out = tmp_path_factory.mktemp("editor") / "base"
    metrics = train_editor_base(synthetic_triples(8), out, tiny_params())
    assert np.isfinite(metrics["vae_loss"]) and np.isfinite(metrics["transformer_loss"])
    return out


def _velocity(transformer, seed=0):
    """One forward pass on fixed random inputs of the tiny Fill transformer (32 px diptych)."""
    g = torch.Generator().manual_seed(seed)
    cfg = transformer.config
    latents = torch.randn(1, 32, cfg.out_channels, generator=g)
    cond = torch.randn(1, 32, cfg.in_channels - cfg.out_channels, generator=g)
    embeds, pooled = torch.randn(1, 5, cfg.joint_attention_dim, generator=g), torch.randn(1, cfg.pooled_projection_dim, generator=g)
    img_ids = FluxFillPipeline._prepare_latent_image_ids(1, 4, 8, "cpu", torch.float32)
    with torch.no_grad():
        return predict_velocity(transformer, latents, torch.tensor([0.5]), cond, embeds, pooled, torch.zeros(5, 3),
                                img_ids, 30.0)


def test_pretrained_base_loads_through_stock_from_pretrained(base_dir):
    pipe = FluxFillPipeline.from_pretrained(base_dir)
    assert pipe.vae.config.scaling_factor != 1.0 and pipe.vae.config.shift_factor != 0.0  # set from the data
    assert pipe.transformer.config.in_channels == 8 * 8 + 4 * pipe.vae_scale_factor**2
    random = build_embedded_pipeline(seed=0)
    assert not torch.equal(pipe.transformer.x_embedder.weight, random.transformer.x_embedder.weight)  # trained


def test_lora_targets_and_gaussian_init():
    transformer = tiny_transformer().eval()
    before = _velocity(transformer)
    transformer.add_adapter(lora_config(32, 32, "gaussian"))
    names = {n.rsplit(".lora_A", 1)[0] for n, _ in transformer.named_parameters() if ".lora_A" in n}
    expected = {"x_embedder"}
    for i in range(2):
        expected |= {f"transformer_blocks.{i}.{m}" for m in
                     ("norm1.linear", "attn.to_q", "attn.to_k", "attn.to_v", "attn.to_out.0", "ff.net.2")}
        expected |= {f"single_transformer_blocks.{i}.{m}" for m in
                     ("norm.linear", "attn.to_q", "attn.to_k", "attn.to_v", "proj_mlp", "proj_out")}
    assert names == expected
    a = transformer.x_embedder.lora_A["default"].weight
    assert a.shape[0] == 32 and a.std().item() == pytest.approx(1 / 32, rel=0.3)  # peft's gaussian: N(0, 1/r)
    assert torch.all(transformer.x_embedder.lora_B["default"].weight == 0)
    torch.testing.assert_close(_velocity(transformer), before)  # B = 0: the adapter starts as the identity


def test_lora_round_trip_through_stock_diffusers(base_dir, tmp_path):
    metrics = train_editor_lora(synthetic_triples(8), base_dir, tmp_path / "lora", tiny_params())
    assert metrics["optimizer_steps"] == 1 and metrics["trainable_params"] > 0  # 2 micro-batches of 4 make batch 8
    saved = load_file(tmp_path / "lora" / LORA_WEIGHT_NAME)
    assert saved and all(k.startswith("transformer.") for k in saved)

    pipe = FluxFillPipeline.from_pretrained(base_dir)
    plain = _velocity(pipe.transformer)
    pipe.load_lora_weights(tmp_path / "lora", weight_name=LORA_WEIGHT_NAME)  # stock loader
    adapter = pipe.transformer.active_adapters()[0]
    loaded = {f"transformer.{k}": v for k, v in get_peft_model_state_dict(pipe.transformer, adapter_name=adapter).items()}
    assert loaded.keys() == saved.keys()
    for key, value in saved.items():
        torch.testing.assert_close(loaded[key], value)
    assert any(v.abs().sum() > 0 for k, v in saved.items() if "lora_B" in k)  # training moved B off zero
    assert not torch.allclose(_velocity(pipe.transformer), plain)
    ours = load_pipeline(base_dir, lora_dir=tmp_path / "lora")
    torch.testing.assert_close(_velocity(ours.transformer), _velocity(pipe.transformer))


def test_lora_training_is_deterministic_given_its_seed(base_dir, tmp_path):
    """Two runs with one seed give the same weights (the LoRA init is seeded, not the global generator's state)."""
    torch.manual_seed(1)
    train_editor_lora(synthetic_triples(4), base_dir, tmp_path / "a", tiny_params())
    torch.manual_seed(2)
    train_editor_lora(synthetic_triples(4), base_dir, tmp_path / "b", tiny_params())
    a, b = load_file(tmp_path / "a" / LORA_WEIGHT_NAME), load_file(tmp_path / "b" / LORA_WEIGHT_NAME)
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)


def test_paper_scale_path_bf16_and_checkpointing(base_dir, tmp_path):
    """The same code with the paper-scale switches: bf16 load, gradient checkpointing, goal generation."""
    params = tiny_params(dtype="bfloat16", gradient_checkpointing=True)
    train_editor_lora(synthetic_triples(4), base_dir, tmp_path / "lora", params)
    pipe = load_pipeline(base_dir, "bfloat16", tmp_path / "lora")
    assert pipe.transformer.dtype == torch.bfloat16 and pipe.vae.dtype == torch.bfloat16
    goals = GoalEditor(pipe, 32, 2, 0.5, 0.25, 30.0).generate([synthetic_triples(1).first[0]],
                                                               ["push the red block to the right"], [0])
    assert goals[0].shape == (128, 128, 3)
    with pytest.raises(ValueError, match="dtype"):
        load_pipeline(base_dir, "float64")


def test_susie_trains_and_generates(base_dir, tmp_path):
    triples = synthetic_triples(8)
    metrics = train_susie(triples, base_dir, tmp_path / "susie", tiny_params())
    assert np.isfinite(metrics["susie_loss"])
    pipe = StableDiffusionInstructPix2PixPipeline.from_pretrained(tmp_path / "susie")
    assert pipe.unet.config.in_channels == 2 * pipe.vae.config.latent_channels
    editor = SusieEditor(tmp_path / "susie", 32, 2, 7.5, 1.5)
    goals = editor.generate(list(triples.first[:2]), triples.instructions[:2], [0, 1])
    assert [g.shape for g in goals] == [(128, 128, 3)] * 2
    np.testing.assert_array_equal(goals[0], editor.generate(list(triples.first[:1]), triples.instructions[:1], [0])[0])
