"""The embedded editor: the FLUX-Fill classes themselves with tiny configs (random init, pretrained in-pipeline).

Layout kept from FLUX.1-Fill: a dual text stack (CLIP pooled + a T5 encoder sequence), a KL VAE whose latents
are packed 2x2, and a transformer whose input is [noisy latents | masked-image latents | mask] per token:
in_channels = 8 * latent_channels + 4 * vae_scale_factor**2, out_channels = 4 * latent_channels.
Scaled down: 8 latent channels and a 4x VAE (two downsamplings) instead of 16 and 8x; 2 double + 2 single
blocks of width 64. The text encoders stay random and frozen (no CLIP / T5 weights ship in a package).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import torch
from diffusers import AutoencoderKL, FlowMatchEulerDiscreteScheduler, FluxFillPipeline, FluxTransformer2DModel
from transformers import CLIPTextConfig, CLIPTextModel, T5Config, T5EncoderModel

from gift_core.editor.tokenizers import VOCAB_SIZE, build_clip_tokenizer

LATENT_CHANNELS = 8
VAE_BLOCKS = (8, 16, 32)  # three blocks, two downsamplings: vae_scale_factor 4
TEXT_DIM = 64
BOS_ID, EOS_ID = VOCAB_SIZE - 2, VOCAB_SIZE - 1

# The tiny editor's T5-slot budget, saved in its tokenizer_2 config (FLUX.1-Fill-dev's says 512).
EMBEDDED_T5_LENGTH = 77
# FLUX.1's scheduler config (dynamic shifting by image sequence length).
SCHEDULER_CONFIG = dict(shift=3.0, use_dynamic_shifting=True, base_shift=0.5, max_shift=1.15,
                        base_image_seq_len=256, max_image_seq_len=4096)


def tiny_vae(block_channels: tuple[int, ...] = VAE_BLOCKS, latent_channels: int = LATENT_CHANNELS) -> AutoencoderKL:
    blocks = len(block_channels)
    return AutoencoderKL(
        in_channels=3, out_channels=3, latent_channels=latent_channels, block_out_channels=block_channels,
        down_block_types=("DownEncoderBlock2D",) * blocks, up_block_types=("UpDecoderBlock2D",) * blocks,
        layers_per_block=1, norm_num_groups=8, sample_size=64, scaling_factor=1.0, shift_factor=0.0,
        use_quant_conv=False, use_post_quant_conv=False,
    )


def tiny_transformer(latent_channels: int = LATENT_CHANNELS, vae_scale_factor: int = 2 ** (len(VAE_BLOCKS) - 1),
                     guidance_embeds: bool = False) -> FluxTransformer2DModel:
    return FluxTransformer2DModel(
        patch_size=1, in_channels=8 * latent_channels + 4 * vae_scale_factor**2, out_channels=4 * latent_channels,
        num_layers=2, num_single_layers=2, attention_head_dim=32, num_attention_heads=2,
        joint_attention_dim=TEXT_DIM, pooled_projection_dim=TEXT_DIM, guidance_embeds=guidance_embeds,
        axes_dims_rope=(8, 12, 12),
    )


def tiny_text_encoders() -> tuple[CLIPTextModel, T5EncoderModel]:
    clip = CLIPTextModel(CLIPTextConfig(
        vocab_size=VOCAB_SIZE, hidden_size=TEXT_DIM, intermediate_size=2 * TEXT_DIM, projection_dim=TEXT_DIM,
        num_hidden_layers=2, num_attention_heads=2, max_position_embeddings=77,
        bos_token_id=BOS_ID, eos_token_id=EOS_ID, pad_token_id=EOS_ID,
    ))
    t5 = T5EncoderModel(T5Config(
        vocab_size=VOCAB_SIZE, d_model=TEXT_DIM, d_kv=32, d_ff=2 * TEXT_DIM, num_layers=2, num_heads=2,
        dropout_rate=0.0, pad_token_id=EOS_ID, eos_token_id=EOS_ID, decoder_start_token_id=EOS_ID,
    ))
    return clip.eval(), t5.eval()


def build_embedded_pipeline(seed: int = 0) -> FluxFillPipeline:
    """A stock FluxFillPipeline with tiny random components (pretrain it with train_editor_base)."""
    torch.manual_seed(seed)
    with tempfile.TemporaryDirectory() as work:
        tokenizer = build_clip_tokenizer(Path(work) / "clip")
        tokenizer_2 = build_clip_tokenizer(Path(work) / "t5", model_max_length=EMBEDDED_T5_LENGTH)
    text_encoder, text_encoder_2 = tiny_text_encoders()
    return FluxFillPipeline(
        scheduler=FlowMatchEulerDiscreteScheduler(**SCHEDULER_CONFIG), vae=tiny_vae().eval(),
        text_encoder=text_encoder, tokenizer=tokenizer, text_encoder_2=text_encoder_2, tokenizer_2=tokenizer_2,
        transformer=tiny_transformer().eval(),
    )
