"""Stage editor_lora: the paper's in-context LoRA recipe on the editor's transformer (peft).

Targets (ICEdit's set, as the paper lists them): x_embedder; in the double-stream blocks norm1.linear,
attn.to_q/k/v, attn.to_out.0 and ff.net.2; in the single-stream blocks norm.linear, attn.to_q/k/v,
proj_mlp and proj_out. Text encoders and VAE stay frozen. Saved in diffusers' LoRA format
(pytorch_lora_weights.safetensors) so stock FluxFillPipeline.load_lora_weights reads it.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import torch
from diffusers import FluxFillPipeline
from diffusers.training_utils import cast_training_params
from peft import LoraConfig
from peft.utils import get_peft_model_state_dict
from tqdm.auto import tqdm

from gift_core.atomic import replace_dir
from gift_core.config import EditorParams
from gift_core.editor.data import Triples
from gift_core.editor.pipeline import LORA_WEIGHT_NAME, load_pipeline
from gift_core.editor.training import batches, encode_fill_examples, flow_matching_loss

LORA_TARGET_MODULES = (
    r"x_embedder"
    r"|transformer_blocks\.\d+\.(norm1\.linear|attn\.to_[qkv]|attn\.to_out\.0|ff\.net\.2)"
    r"|single_transformer_blocks\.\d+\.(norm\.linear|attn\.to_[qkv]|proj_mlp|proj_out)"
)


def lora_config(rank: int, alpha: float, init: str = "gaussian") -> LoraConfig:
    return LoraConfig(r=rank, lora_alpha=alpha, init_lora_weights=init if init == "gaussian" else True,
                      target_modules=LORA_TARGET_MODULES)


def save_lora(transformer, out_dir: Path) -> Path:
    FluxFillPipeline.save_lora_weights(
        out_dir, transformer_lora_layers=get_peft_model_state_dict(transformer), weight_name=LORA_WEIGHT_NAME,
        transformer_lora_adapter_metadata=transformer.peft_config["default"].to_dict())
    return Path(out_dir) / LORA_WEIGHT_NAME


def train_editor_lora(triples: Triples, base: str | Path, out_dir: str | Path, params: EditorParams,
                      seed: int = 0) -> dict:
    """Train the LoRA on the train split's triples; writes out_dir/pytorch_lora_weights.safetensors atomically."""
    start = time.perf_counter()
    p = params.lora
    pipe = load_pipeline(base, params.dtype)
    for model in (pipe.vae, pipe.text_encoder, pipe.text_encoder_2, pipe.transformer):
        model.requires_grad_(False)
    transformer = pipe.transformer
    torch.manual_seed(seed)   # peft draws the gaussian LoRA init from the global generator
    transformer.add_adapter(lora_config(p.rank, p.alpha, p.init))
    cast_training_params(transformer, dtype=torch.float32)  # LoRA weights train in fp32 under a bf16 base
    if params.gradient_checkpointing:
        transformer.enable_gradient_checkpointing()
    examples = encode_fill_examples(pipe, triples.first, triples.last, triples.instructions, params.resolution)
    trainable = [q for q in transformer.parameters() if q.requires_grad]
    optimizer = torch.optim.AdamW(trainable, lr=p.lr)
    generator = torch.Generator().manual_seed(seed)
    transformer.train()
    accumulation = p.accumulation(int(os.environ.get("WORLD_SIZE", "1")))   # WORLD_SIZE: set by accelerate launch
    epoch_losses, updates = [], 0
    for epoch in tqdm(range(p.epochs), desc="editor LoRA", leave=False):
        losses = []
        micro_batches = list(batches(len(examples), p.batch_size, generator))
        for i, index in enumerate(micro_batches):
            loss = flow_matching_loss(transformer, examples, index, generator, params.guidance_scale,
                                      p.text_dropout, p.image_dropout)
            (loss / accumulation).backward()
            losses.append(loss.item())
            if (i + 1) % accumulation == 0 or i + 1 == len(micro_batches):
                torch.nn.utils.clip_grad_norm_(trainable, 1.0)
                optimizer.step()
                optimizer.zero_grad()
                updates += 1
        epoch_losses.append(float(np.mean(losses)))
    transformer.eval()
    with replace_dir(Path(out_dir)) as partial:
        save_lora(transformer, partial)
    return {"lora_loss_first_epoch": epoch_losses[0], "lora_loss": epoch_losses[-1], "optimizer_steps": updates,
            "trainable_params": sum(q.numel() for q in trainable), "n_triples": len(triples),
            "seconds": time.perf_counter() - start}
