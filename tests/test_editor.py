"""The goal editor's geometry, prompt, injection schedule and the tiny pipeline end to end (no training)."""

import numpy as np
import pytest
import torch

from gift_core.editor.diptych import crop_goal, diptych_mask, goal_token_mask, make_diptych, resize
from gift_core.editor.embedded import build_embedded_pipeline
from gift_core.editor.pipeline import GoalEditor, InjectionSchedule, StructureInjection, sigma_schedule
from gift_core.editor.prompt import format_prompt
from gift_core.editor.tokenizers import VOCAB_SIZE, build_clip_tokenizer
from editor_helpers import scene

torch.set_num_threads(1)  # on a shared 2-core machine, 2 torch threads ran this file ~40x slower


@pytest.fixture(scope="module")
def pipe():
    pipe = build_embedded_pipeline(seed=0)
    pipe.set_progress_bar_config(disable=True)
    return pipe


def test_prompt_is_the_papers_template():
    assert format_prompt("  open the top drawer. ") == (
        "A side-by-side image of the same scene: the left depicts the observation of our robot, while the right "
        "mirrors the left but the observation is obtained after completing the task specified by open the top "
        "drawer.")
    with pytest.raises(ValueError, match="non-empty"):
        format_prompt("  ")


def test_clip_tokenizer_is_the_real_vocabulary(pipe):
    assert len(pipe.tokenizer) == VOCAB_SIZE
    assert pipe.tokenizer("a photo of a cat").input_ids == [49406, 320, 1125, 539, 320, 2368, 49407]
    # the T5 slot shares the vocabulary and holds the whole prompt without truncation
    ids = pipe.tokenizer_2(format_prompt("put the red cube into the basket")).input_ids
    assert len(ids) < pipe.tokenizer_2.model_max_length


def test_each_text_encoder_gets_its_own_token_budget(pipe, tmp_path):
    """T5 is cut at its tokenizer's own budget (FLUX.1-Fill-dev's 512), not CLIP's 77; CLIP keeps 77."""
    from diffusers import FluxFillPipeline

    paper_like = FluxFillPipeline(**{**pipe.components,
                                     "tokenizer_2": build_clip_tokenizer(tmp_path, model_max_length=512)})
    long_instruction = " and then ".join(["put the red cube into the basket"] * 8)
    assert len(paper_like.tokenizer_2(format_prompt(long_instruction)).input_ids) > 77
    embeds, pooled, _ = GoalEditor(paper_like, 32, 2, 0.5, 0.25, 30.0).encode_prompts([long_instruction])
    assert embeds.shape[1] == 512 and paper_like.tokenizer.model_max_length == 77
    # the embedded editor keeps the small budget its own tokenizer_2 config states
    assert GoalEditor(pipe, 32, 2, 0.5, 0.25, 30.0).encode_prompts(["pick"])[0].shape[1] == 77


def test_diptych_geometry():
    left, right = scene(10, 10, "red"), scene(60, 90, "blue")
    diptych = make_diptych(left, right, 32)
    assert diptych.shape == (32, 64, 3)
    np.testing.assert_array_equal(diptych[:, :32], resize(left, 32))
    np.testing.assert_array_equal(diptych[:, 32:], resize(right, 32))
    np.testing.assert_array_equal(make_diptych(left, None, 32)[:, 32:], resize(left, 32))
    assert crop_goal(diptych, 128).shape == (128, 128, 3)
    np.testing.assert_array_equal(crop_goal(diptych, 32), resize(right, 32))
    mask = diptych_mask(32)
    assert mask.shape == (32, 64) and mask[:, :32].sum() == 0 and mask[:, 32:].min() == 1
    with pytest.raises(ValueError, match="r x 2r"):
        crop_goal(np.zeros((32, 32, 3), np.uint8), 32)
    with pytest.raises(ValueError, match="uint8"):
        make_diptych(left.astype(np.float32), None, 32)


def test_goal_tokens_are_the_right_panel_of_the_packed_latent(pipe):
    # a latent whose right half is 1 packs into tokens that are 1 exactly where goal_token_mask says
    latent = torch.zeros(1, 8, 4, 8)
    latent[..., 4:] = 1.0
    packed = pipe._pack_latents(latent, 1, 8, 4, 8)
    tokens = goal_token_mask(4, 8)
    assert tokens.tolist() == [False, False, True, True] * 2
    assert torch.all(packed[0, tokens] == 1) and torch.all(packed[0, ~tokens] == 0)
    # and the Fill mask, packed by FluxFillPipeline, covers exactly those tokens
    editor = GoalEditor(pipe, 32, 4, 0.5, 0.25, 30.0)
    _, masks = editor.diptych_inputs([scene(10, 10, "red")])
    mask = pipe.mask_processor.preprocess(masks, height=32, width=64)
    image = torch.zeros(1, 3, 32, 64)
    mask_latents, _ = pipe.prepare_mask_latents(mask, image, 1, 8, 1, 32, 64, torch.float32, "cpu", None)
    tokens = goal_token_mask(32 // pipe.vae_scale_factor, 64 // pipe.vae_scale_factor)
    assert mask_latents.shape[1] == len(tokens)
    assert torch.all(mask_latents[0, tokens] == 1) and torch.all(mask_latents[0, ~tokens] == 0)


@pytest.mark.parametrize("steps, frac, blending", [
    (20, 0.25, [0, 1, 2, 3, 4]),   # the paper: the first 25% of 20 steps
    (4, 0.25, [0]),                # turbo
    (30, 0.1, [0, 1, 2]),          # 0.1 * 30 is 3.0000000000000004 in floats
    (10, 0.25, [0, 1, 2]),         # 2.5: step 2 starts before the 25% mark, so it blends
    (8, 0.0, []),
    (3, 1.0, [0, 1, 2]),
])
def test_injection_schedule_steps(steps, frac, blending):
    schedule = InjectionSchedule(steps, 0.5, frac)
    assert [i for i in range(steps) if schedule.blends(i)] == blending
    assert schedule.n_blend == len(blending)


def test_injection_schedule_rejects_bad_values():
    with pytest.raises(ValueError, match="alpha"):
        InjectionSchedule(20, 1.5, 0.25)
    with pytest.raises(ValueError, match="steps"):
        InjectionSchedule(0, 0.5, 0.25)


def test_structure_injection_blends_goal_tokens_with_weight_alpha():
    schedule = InjectionSchedule(4, 0.3, 0.5)  # blends before steps 0 and 1
    trajectory = [torch.full((1, 8, 2), float(10 * (i + 1))) for i in range(5)]
    tokens = goal_token_mask(4, 8)
    injection = StructureInjection(schedule, trajectory, tokens)
    latents = torch.ones(1, 8, 2)
    out = injection(None, 0, None, {"latents": latents})["latents"]  # after step 0: the input of step 1
    np.testing.assert_allclose(out[0, tokens], 0.3 * 1 + 0.7 * 20)
    np.testing.assert_allclose(out[0, ~tokens], 1.0)
    unchanged = injection(None, 1, None, {"latents": latents})["latents"]  # input of step 2: no blend
    assert torch.equal(unchanged, latents)
    assert injection.applied == [1]


def test_sigma_schedule_is_the_one_the_pipeline_uses(pipe):
    editor = GoalEditor(pipe, 32, 6, 0.5, 0.25, 30.0)
    sigmas = sigma_schedule(pipe, 6, 32, 64)
    assert len(sigmas) == 7 and sigmas[0] == 1.0 and sigmas[-1] == 0.0
    assert torch.all(sigmas[:-1] > sigmas[1:])
    editor.generate([scene(10, 10, "red")], ["push the red block"], [0])
    torch.testing.assert_close(pipe.scheduler.sigmas, sigmas)


def test_inversion_step_is_rf_solver_second_order(pipe):
    editor = GoalEditor(pipe, 32, 2, 0.5, 0.25, 30.0)
    torch.manual_seed(0)
    seq, channels = 32, 32  # 32 px panels: a 4 x 8 grid of packed tokens, 4 * 8 latent channels
    clean, cond = torch.randn(1, seq, channels), torch.randn(1, seq, channels + 64)
    embeds, pooled, text_ids = editor.encode_prompts(["push the red block"])
    from gift_core.editor.pipeline import latent_image_ids
    inputs = (cond, embeds, pooled, text_ids, latent_image_ids(pipe, 1, 32, 64))
    sigmas = torch.tensor([1.0, 0.4, 0.0])
    with torch.no_grad():
        trajectory = editor.invert(clean, sigmas, *inputs)
        assert len(trajectory) == 3 and torch.equal(trajectory[-1], clean)
        # z_{i-1} = z + h v + h^2 / 2 * dv/dsigma, dv/dsigma by a finite difference over h / 2
        z, sigma, h = clean, 0.0, 0.4
        v = editor.velocity(z, sigma, *inputs)
        dv = (editor.velocity(z + h / 2 * v, sigma + h / 2, *inputs) - v) / (h / 2)
        torch.testing.assert_close(trajectory[1], z + h * v + h**2 / 2 * dv, rtol=1e-4, atol=1e-5)


def test_tiny_pipeline_end_to_end(pipe):
    observations = [scene(10, 10, "red"), scene(50, 30, "blue")]
    instructions = ["push the red block to the right", "push the blue block to the right"]
    editor = GoalEditor(pipe, 32, 8, 0.5, 0.25, 30.0)
    goals = editor.generate(observations, instructions, [1, 2])
    assert [g.shape for g in goals] == [(128, 128, 3)] * 2 and goals[0].dtype == np.uint8
    assert editor.last_injection.applied == [0, 1]        # ceil(0.25 * 8) steps blend
    again = editor.generate(observations, instructions, [1, 2])
    np.testing.assert_array_equal(goals[0], again[0])     # same seed, same goal
    other_seed = editor.generate(observations, instructions, [3, 2])
    assert not np.array_equal(goals[0], other_seed[0])
    # the injection reaches the pipeline's latents: without it (alpha = 1) the goal changes
    no_injection = GoalEditor(pipe, 32, 8, 1.0, 0.25, 30.0).generate(observations, instructions, [1, 2])
    assert not np.array_equal(goals[0], no_injection[0])
    with pytest.raises(ValueError, match="must match"):
        editor.generate(observations, instructions[:1], [1, 2])


def test_vae_training_options_train_and_reject_bad_values():
    from gift_core.editor.embedded import tiny_vae
    from gift_core.editor.pretrain import train_vae

    frames = np.stack([scene(4 * k, 8 * k, "red", size=32) for k in range(4)])
    for kwargs in ({"schedule": "cosine"}, {"crop": 16}):
        torch.manual_seed(0)
        vae = tiny_vae((8, 16))
        before = [p.detach().clone() for p in vae.parameters()]
        metrics = train_vae(vae, frames, 2, 2, 1e-3, torch.Generator().manual_seed(0), **kwargs)
        assert np.isfinite(metrics["vae_psnr"])
        assert any(not torch.equal(a, b) for a, b in zip(before, vae.parameters()))
    assert tiny_vae((8, 16), latent_channels=4).config.latent_channels == 4
    with pytest.raises(ValueError, match="schedule 'linear'"):
        train_vae(tiny_vae(), frames, 1, 2, 1e-3, torch.Generator(), schedule="linear")
    with pytest.raises(ValueError, match="crop 10"):   # not a multiple of the 4x VAE's downsampling
        train_vae(tiny_vae(), frames, 1, 2, 1e-3, torch.Generator(), crop=10)
    with pytest.raises(ValueError, match="crop 64"):   # larger than the frames
        train_vae(tiny_vae(), frames, 1, 2, 1e-3, torch.Generator(), crop=64)
