"""The `susie` goal source: an InstructPix2Pix-style editor in the manner of SuSIE, trained on the same triples.

Stock diffusers StableDiffusionInstructPix2PixPipeline with a tiny UNet2DConditionModel. It conditions
by concatenating the observation's latents to the noisy goal latents and on the raw instruction (no
in-context prompt, no diptych, no inversion or structure injection). It shares the embedded editor's
pretrained VAE and (random, frozen) CLIP text encoder, as SuSIE shares Stable Diffusion's. Training is
IP2P's: epsilon prediction on a DDPM schedule, with text and image conditioning dropped independently.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from diffusers import (DDPMScheduler, EulerAncestralDiscreteScheduler, FluxFillPipeline,
                       StableDiffusionInstructPix2PixPipeline, UNet2DConditionModel)
from tqdm.auto import tqdm

from gift_core.atomic import replace_dir
from gift_core.config import EditorParams
from gift_core.editor.data import Triples
from gift_core.editor.diptych import resize, to_tensor
from gift_core.editor.training import sample_batch

SCHEDULE = dict(num_train_timesteps=1000, beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear")


def tiny_unet(latent_channels: int, text_dim: int, sample_size: int) -> UNet2DConditionModel:
    return UNet2DConditionModel(
        sample_size=sample_size, in_channels=2 * latent_channels, out_channels=latent_channels,
        block_out_channels=(32, 64), layers_per_block=1, norm_num_groups=16, cross_attention_dim=text_dim,
        attention_head_dim=8, down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"),
        up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"),
    )


def _text_embeddings(text_encoder, tokenizer, prompts: list[str]) -> torch.Tensor:
    ids = tokenizer(prompts, padding="max_length", max_length=tokenizer.model_max_length, truncation=True,
                    return_tensors="pt").input_ids
    return text_encoder(ids)[0]


def train_susie(triples: Triples, base: str | Path, out_dir: str | Path, params: EditorParams, seed: int = 0) -> dict:
    """Train the IP2P-style editor on the triples; saves a StableDiffusionInstructPix2PixPipeline folder."""
    start = time.perf_counter()
    s, r = params.susie, params.resolution
    flux = FluxFillPipeline.from_pretrained(str(base))
    vae, text_encoder, tokenizer = flux.vae.eval(), flux.text_encoder.eval(), flux.tokenizer
    torch.manual_seed(seed)   # the UNet's initial weights come from the global generator
    unet = tiny_unet(vae.config.latent_channels, text_encoder.config.hidden_size, r // flux.vae_scale_factor)
    scheduler = DDPMScheduler(**SCHEDULE)
    with torch.no_grad():
        encode = lambda frames: torch.cat([  # noqa: E731
            vae.encode(to_tensor(np.stack([resize(f, r) for f in frames[i : i + 64]]))).latent_dist.mode()
            for i in range(0, len(frames), 64)])
        observation, goal = encode(triples.first), encode(triples.last) * vae.config.scaling_factor
        text = _text_embeddings(text_encoder, tokenizer, triples.instructions)
        empty = _text_embeddings(text_encoder, tokenizer, [""])
    generator = torch.Generator().manual_seed(seed)
    optimizer = torch.optim.AdamW(unet.parameters(), lr=s.lr)
    losses = []
    for _ in tqdm(range(s.train_steps), desc="susie", leave=False):
        index = sample_batch(len(goal), s.batch_size, generator)
        noise = torch.randn(goal[index].shape, generator=generator)
        t = torch.randint(0, scheduler.config.num_train_timesteps, (len(index),), generator=generator)
        cond_text, cond_image = text[index].clone(), observation[index].clone()
        cond_text[torch.rand(len(index), generator=generator) < s.text_dropout] = empty[0]
        cond_image[torch.rand(len(index), generator=generator) < s.image_dropout] = 0.0
        noisy = scheduler.add_noise(goal[index], noise, t)
        prediction = unet(torch.cat([noisy, cond_image], dim=1), t, encoder_hidden_states=cond_text).sample
        loss = torch.nn.functional.mse_loss(prediction, noise)
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(unet.parameters(), 1.0)
        optimizer.step()
        losses.append(loss.item())
    pipe = StableDiffusionInstructPix2PixPipeline(
        vae=vae, text_encoder=text_encoder, tokenizer=tokenizer, unet=unet.eval(),
        scheduler=EulerAncestralDiscreteScheduler(**SCHEDULE), safety_checker=None, feature_extractor=None,
        requires_safety_checker=False)
    with replace_dir(Path(out_dir)) as partial:
        pipe.save_pretrained(partial)
    return {"susie_loss_first": float(np.mean(losses[:50])), "susie_loss": float(np.mean(losses[-50:])),
            "n_triples": len(triples), "seconds": time.perf_counter() - start}


class SusieEditor:
    """Observation + raw instruction -> goal, through the stock IP2P pipeline (CFG on text and image)."""

    def __init__(self, folder: str | Path, resolution: int, steps: int, guidance_scale: float,
                 image_guidance_scale: float):
        self.pipe = StableDiffusionInstructPix2PixPipeline.from_pretrained(str(folder), safety_checker=None,
                                                                           requires_safety_checker=False)
        self.pipe.set_progress_bar_config(disable=True)
        self.resolution, self.steps = resolution, steps
        self.guidance_scale, self.image_guidance_scale = guidance_scale, image_guidance_scale

    @torch.no_grad()
    def generate(self, observations: list[np.ndarray], instructions: list[str], seeds: list[int]) -> list[np.ndarray]:
        r = self.resolution
        images = np.stack([resize(o, r) for o in observations]).astype(np.float32) / 255.0
        output = self.pipe(prompt=list(instructions), image=images, num_inference_steps=self.steps,
                           guidance_scale=self.guidance_scale, image_guidance_scale=self.image_guidance_scale,
                           generator=[torch.Generator().manual_seed(s) for s in seeds], output_type="np").images
        goals = (np.clip(output, 0, 1) * 255).round().astype(np.uint8)
        return [resize(g, o.shape[0]) for g, o in zip(goals, observations)]
