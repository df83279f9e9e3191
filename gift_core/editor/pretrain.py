"""Stage editor_pretrain: train the embedded editor's tiny VAE and transformer on the dataset's frames.

This is the stand-in for the public FLUX.1-Fill checkpoint, and is reported as such: the VAE learns to
autoencode frames, the transformer learns the same in-context Fill task the LoRA later refines (rectified
flow on [first | last] diptychs with the paper's prompt, right half masked). Text encoders stay random.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from gift_core.atomic import replace_dir
from gift_core.config import EditorParams
from gift_core.editor.data import Triples
from gift_core.editor.diptych import resize, to_tensor
from gift_core.editor.embedded import build_embedded_pipeline
from gift_core.editor.training import encode_fill_examples, flow_matching_loss, sample_batch

KL_WEIGHT = 1e-6
LR_SCHEDULES = {
    "constant": lambda optimizer, steps: torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: 1.0),
    "cosine": lambda optimizer, steps: torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, max(1, steps)),
}


def _mean(values: list[float], last: int = 50) -> float:
    return float(np.mean(values[-last:]))


def train_vae(vae, frames: np.ndarray, steps: int, batch_size: int, lr: float, generator: torch.Generator,
              schedule: str = "constant", crop: int | None = None) -> dict:
    """Autoencoder training on uint8 (N, r, r, 3) frames; then sets shift/scaling factors from the latents.

    schedule: "constant" lr, or "cosine" decay to 0 over the steps. crop: train on random crop x crop windows
    (one offset per batch; the VAE is convolutional, so a step costs about (crop / r)^2 of a full-frame one)."""
    if schedule not in LR_SCHEDULES:
        raise ValueError(f"unknown VAE lr schedule {schedule!r}; valid: {list(LR_SCHEDULES)}")
    side = frames.shape[1]
    if crop is not None and not (0 < crop <= side and crop % 2 ** (len(vae.config.block_out_channels) - 1) == 0):
        raise ValueError(f"VAE crop {crop} must be in (0, {side}] and a multiple of the VAE's downsampling")
    images = to_tensor(frames)
    optimizer = torch.optim.AdamW(vae.parameters(), lr=lr)
    scheduler = LR_SCHEDULES[schedule](optimizer, steps)
    vae.train()
    losses = []
    for _ in tqdm(range(steps), desc="editor VAE", leave=False):
        x = images[sample_batch(len(images), batch_size, generator)]
        if crop is not None:
            top, left = torch.randint(0, side - crop + 1, (2,), generator=generator).tolist()
            x = x[:, :, top : top + crop, left : left + crop]
        posterior = vae.encode(x).latent_dist
        reconstruction = vae.decode(posterior.sample(generator)).sample
        loss = torch.nn.functional.mse_loss(reconstruction, x) + KL_WEIGHT * posterior.kl().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        scheduler.step()
        losses.append(loss.item())
    vae.eval()
    with torch.no_grad():
        latents = torch.cat([vae.encode(images[i : i + 64]).latent_dist.mode() for i in range(0, len(images), 64)])
        reconstruction = torch.cat([vae.decode(latents[i : i + 64]).sample for i in range(0, len(latents), 64)])
    mse = torch.mean(((reconstruction.clamp(-1, 1) - images) / 2) ** 2).item()
    vae.register_to_config(shift_factor=latents.mean().item(), scaling_factor=1.0 / latents.std().item())
    return {"vae_loss": _mean(losses), "vae_psnr": float(10 * np.log10(1.0 / max(mse, 1e-10)))}


def train_transformer(pipe, triples: Triples, resolution: int, steps: int, batch_size: int, lr: float,
                      guidance_scale: float, generator: torch.Generator) -> dict:
    examples = encode_fill_examples(pipe, triples.first, triples.last, triples.instructions, resolution)
    transformer = pipe.transformer
    optimizer = torch.optim.AdamW(transformer.parameters(), lr=lr)
    transformer.train()
    losses = []
    for _ in tqdm(range(steps), desc="editor transformer", leave=False):
        loss = flow_matching_loss(transformer, examples, sample_batch(len(examples), batch_size, generator),
                                  generator, guidance_scale)
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(transformer.parameters(), 1.0)
        optimizer.step()
        losses.append(loss.item())
    transformer.eval()
    return {"transformer_loss_first": _mean(losses[:50]), "transformer_loss": _mean(losses)}


def train_editor_base(triples: Triples, out_dir: str | Path, params: EditorParams, seed: int = 0) -> dict:
    """Build the tiny FLUX-Fill editor, pretrain it on the triples, save it for FluxFillPipeline.from_pretrained."""
    start = time.perf_counter()
    generator = torch.Generator().manual_seed(seed)
    pipe = build_embedded_pipeline(seed)
    r, p = params.resolution, params.pretrain
    frames = np.stack([resize(f, r) for f in np.concatenate([triples.first, triples.last])])
    metrics = train_vae(pipe.vae, frames, p.vae_steps, p.batch_size, p.lr, generator)
    metrics.update(train_transformer(pipe, triples, r, p.transformer_steps, p.batch_size, p.lr,
                                     params.guidance_scale, generator))
    with replace_dir(Path(out_dir)) as partial:
        pipe.save_pretrained(partial)
    return {**metrics, "n_triples": len(triples), "seconds": time.perf_counter() - start}
