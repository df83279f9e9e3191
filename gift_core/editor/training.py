"""Shared pieces of the editor's training: the in-context Fill examples and the rectified-flow loss."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from diffusers import FluxFillPipeline

from gift_core.editor.diptych import diptych_mask, make_diptych
from gift_core.editor.pipeline import fill_condition, latent_image_ids, pack_latents, predict_velocity
from gift_core.editor.prompt import format_prompt, t5_budget


@dataclass
class FillExamples:
    """Pre-encoded diptychs [first | last] (frozen VAE and text encoders): what the transformer trains on."""

    clean: torch.Tensor           # (N, seq, 4c) packed latents of [first | last]
    cond: torch.Tensor            # (N, seq, 4c + 4f^2) masked-image latents ([first | 0]) and mask
    prompt_embeds: torch.Tensor   # (N, L, D)
    pooled: torch.Tensor          # (N, D)
    empty_embeds: torch.Tensor    # (1, L, D): the dropped text condition (empty prompt)
    empty_pooled: torch.Tensor    # (1, D)
    text_ids: torch.Tensor
    img_ids: torch.Tensor

    def __len__(self) -> int:
        return len(self.clean)


@torch.no_grad()
def encode_fill_examples(pipe: FluxFillPipeline, first: np.ndarray, last: np.ndarray, instructions: list[str],
                         resolution: int, chunk: int = 64) -> FillExamples:
    r = resolution
    parts = {"clean": [], "cond": [], "prompt_embeds": [], "pooled": []}
    mask = np.repeat(diptych_mask(r)[None, :, :, None], min(chunk, len(first)), axis=0)
    for start in range(0, len(first), chunk):
        stop = min(start + chunk, len(first))
        diptychs = np.stack([make_diptych(f, g, r) for f, g in zip(first[start:stop], last[start:stop])])
        image = pipe.image_processor.preprocess(diptychs.astype(np.float32) / 255.0, height=r, width=2 * r)
        mask_t = pipe.mask_processor.preprocess(mask[: stop - start], height=r, width=2 * r)
        parts["clean"].append(pack_latents(pipe, image))
        parts["cond"].append(fill_condition(pipe, image, mask_t, torch.Generator().manual_seed(start)))
        embeds, pooled, _ = pipe.encode_prompt([format_prompt(i) for i in instructions[start:stop]], None,
                                               max_sequence_length=t5_budget(pipe))
        parts["prompt_embeds"].append(embeds)
        parts["pooled"].append(pooled)
    empty_embeds, empty_pooled, text_ids = pipe.encode_prompt([""], None, max_sequence_length=t5_budget(pipe))
    return FillExamples(**{k: torch.cat(v) for k, v in parts.items()}, empty_embeds=empty_embeds,
                        empty_pooled=empty_pooled, text_ids=text_ids, img_ids=latent_image_ids(pipe, 1, r, 2 * r))


def flow_matching_loss(transformer, examples: FillExamples, index: torch.Tensor, generator: torch.Generator,
                       guidance_scale: float, text_dropout: float = 0.0, image_dropout: float = 0.0) -> torch.Tensor:
    """Rectified flow on the whole diptych: x_s = (1-s) x0 + s eps, target eps - x0, s ~ U(0, 1).

    Text-condition dropout swaps a sample's prompt for the empty prompt; image-condition dropout zeroes its
    masked-image latents (the mask channels stay).
    """
    clean, cond = examples.clean[index], examples.cond[index].clone()
    prompt_embeds, pooled = examples.prompt_embeds[index].clone(), examples.pooled[index].clone()
    batch, device = len(index), clean.device
    drop_text = torch.rand(batch, generator=generator) < text_dropout
    drop_image = torch.rand(batch, generator=generator) < image_dropout
    prompt_embeds[drop_text] = examples.empty_embeds.to(prompt_embeds.dtype)
    pooled[drop_text] = examples.empty_pooled.to(pooled.dtype)
    cond[drop_image, :, : clean.shape[-1]] = 0.0
    sigmas = torch.rand(batch, generator=generator).to(device, clean.dtype)
    noise = torch.randn(clean.shape, generator=generator).to(device, clean.dtype)
    noisy = (1.0 - sigmas[:, None, None]) * clean + sigmas[:, None, None] * noise
    prediction = predict_velocity(transformer, noisy, sigmas, cond, prompt_embeds, pooled, examples.text_ids,
                                  examples.img_ids, guidance_scale)
    return torch.nn.functional.mse_loss(prediction.float(), (noise - clean).float())


def batches(n: int, batch_size: int, generator: torch.Generator):
    """Shuffled index batches covering 0..n-1 once (one epoch)."""
    order = torch.randperm(n, generator=generator)
    for start in range(0, n, batch_size):
        yield order[start : start + batch_size]


def sample_batch(n: int, batch_size: int, generator: torch.Generator) -> torch.Tensor:
    return torch.randint(0, n, (batch_size,), generator=generator)
