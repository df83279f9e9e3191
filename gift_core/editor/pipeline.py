"""The goal editor: a stock FluxFillPipeline plus what the paper adds.

- the diptych (observation left, masked right) and the in-context prompt;
- latent inversion of the mirrored diptych [obs | obs] with RF-Solver's second-order step (Wang et al.,
  "Taming Rectified Flow for Inversion and Editing"), giving z_o(sigma) for every sigma of the schedule;
- observation-structure injection, z_g <- a * z_g + (1 - a) * z_o(sigma_i), on the goal-half tokens of
  the packed latent, before each step i < inject_frac * steps (so ceil(inject_frac * steps) steps blend:
  5 of 20 at the paper's 0.25). Step 0's blend is applied to the initial latents, the others through
  FluxFillPipeline's `callback_on_step_end` after step i - 1.
The denoising itself is FluxFillPipeline.__call__, untouched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from diffusers import FluxFillPipeline
from diffusers.pipelines.flux.pipeline_flux_fill import calculate_shift, retrieve_timesteps

from gift_core.editor.diptych import crop_goal, diptych_mask, goal_token_mask, make_diptych
from gift_core.editor.prompt import format_prompt, t5_budget

DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
LORA_WEIGHT_NAME = "pytorch_lora_weights.safetensors"


@dataclass(frozen=True)
class InjectionSchedule:
    """Which denoising steps blend the observation structure into the goal half, and with what weight."""

    steps: int
    alpha: float
    inject_frac: float

    def __post_init__(self):
        if self.steps < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps}")
        if not 0.0 <= self.alpha <= 1.0 or not 0.0 <= self.inject_frac <= 1.0:
            raise ValueError(f"alpha and inject_frac must lie in [0, 1], got {self.alpha}, {self.inject_frac}")

    @property
    def n_blend(self) -> int:
        """Step i blends iff i < inject_frac * steps (rounded to 1e-9 against float noise)."""
        return min(self.steps, math.ceil(round(self.inject_frac * self.steps, 9)))

    def blends(self, step: int) -> bool:
        return step < self.n_blend


@dataclass
class StructureInjection:
    """Blends z_o into the goal tokens; used on the initial latents (step 0) and as the step-end callback."""

    schedule: InjectionSchedule
    trajectory: list[torch.Tensor]      # z_o at schedule position i (sigma_i), packed (B, seq, C)
    goal_tokens: torch.Tensor           # bool (seq,)
    applied: list[int] = field(default_factory=list)

    def blend(self, latents: torch.Tensor, step: int) -> torch.Tensor:
        if not self.schedule.blends(step):
            return latents
        a = self.schedule.alpha
        latents = latents.clone()
        observation = self.trajectory[step][:, self.goal_tokens].to(latents.dtype)
        latents[:, self.goal_tokens] = a * latents[:, self.goal_tokens] + (1.0 - a) * observation
        self.applied.append(step)
        return latents

    def __call__(self, pipe, step: int, timestep, callback_kwargs: dict) -> dict:
        # Called after step `step`: the latents now sit at sigma_{step+1}, the input of the next step.
        return {"latents": self.blend(callback_kwargs["latents"], step + 1)}


def fill_condition(pipe: FluxFillPipeline, image: torch.Tensor, mask: torch.Tensor, generators=None) -> torch.Tensor:
    """[masked-image latents | mask] per packed token, computed by FluxFillPipeline.prepare_mask_latents."""
    device, dtype = pipe._execution_device, pipe.transformer.dtype
    height, width = image.shape[-2:]
    mask_latents, masked_latents = pipe.prepare_mask_latents(
        mask, (image * (1 - mask)).to(device, dtype), len(image), pipe.vae.config.latent_channels, 1,
        height, width, dtype, device, generators)
    return torch.cat((masked_latents, mask_latents), dim=-1)


def pack_latents(pipe: FluxFillPipeline, image: torch.Tensor) -> torch.Tensor:
    """Pixels in [-1, 1] -> packed, shifted and scaled latents (posterior mode)."""
    vae = pipe.vae
    latents = vae.encode(image.to(pipe._execution_device, vae.dtype)).latent_dist.mode()
    latents = (latents - vae.config.shift_factor) * vae.config.scaling_factor
    b, c, h, w = latents.shape
    return pipe._pack_latents(latents.to(pipe.transformer.dtype), b, c, h, w)


def latent_image_ids(pipe: FluxFillPipeline, batch: int, height: int, width: int) -> torch.Tensor:
    """Positional ids of the packed tokens of a height x width image."""
    factor = pipe.vae_scale_factor * 2
    return pipe._prepare_latent_image_ids(batch, height // factor, width // factor, pipe._execution_device,
                                          pipe.transformer.dtype)


def predict_velocity(transformer, latents, sigmas, cond, prompt_embeds, pooled, text_ids, img_ids,
                     guidance_scale: float) -> torch.Tensor:
    """The Fill transformer's flow velocity (noise - data) at per-sample sigmas, exactly as __call__ invokes it."""
    guidance = None
    if transformer.config.guidance_embeds:
        guidance = torch.full((latents.shape[0],), guidance_scale, device=latents.device, dtype=torch.float32)
    return transformer(hidden_states=torch.cat((latents, cond), dim=2), timestep=sigmas, guidance=guidance,
                       pooled_projections=pooled, encoder_hidden_states=prompt_embeds, txt_ids=text_ids,
                       img_ids=img_ids, return_dict=False)[0]


def sigma_schedule(pipe: FluxFillPipeline, steps: int, height: int, width: int) -> torch.Tensor:
    """The sigmas FluxFillPipeline.__call__ will use (steps + 1 values, 1.0 down to 0.0)."""
    image_seq_len = (height // pipe.vae_scale_factor // 2) * (width // pipe.vae_scale_factor // 2)
    config = pipe.scheduler.config
    mu = calculate_shift(image_seq_len, config.get("base_image_seq_len", 256), config.get("max_image_seq_len", 4096),
                         config.get("base_shift", 0.5), config.get("max_shift", 1.15))
    retrieve_timesteps(pipe.scheduler, steps, pipe._execution_device, sigmas=np.linspace(1.0, 1 / steps, steps), mu=mu)
    return pipe.scheduler.sigmas.clone()


class GoalEditor:
    """Observation + instruction -> goal image, with inversion and observation-structure injection."""

    def __init__(self, pipe: FluxFillPipeline, resolution: int, steps: int, alpha: float, inject_frac: float,
                 guidance_scale: float, max_sequence_length: int | None = None):
        factor = pipe.vae_scale_factor * 2
        if resolution % factor:
            raise ValueError(f"resolution {resolution} must be a multiple of {factor} for this VAE")
        self.pipe, self.resolution = pipe, resolution
        self.schedule = InjectionSchedule(steps, alpha, inject_frac)
        self.guidance_scale = guidance_scale
        self.max_sequence_length = max_sequence_length or t5_budget(pipe)   # default: the T5 tokenizer's own
        self.last_injection: StructureInjection | None = None

    @property
    def device(self) -> torch.device:
        return self.pipe._execution_device

    @property
    def dtype(self) -> torch.dtype:
        return self.pipe.transformer.dtype

    def encode_prompts(self, instructions: list[str]):
        return self.pipe.encode_prompt(prompt=[format_prompt(i) for i in instructions], prompt_2=None,
                                       device=self.device, max_sequence_length=self.max_sequence_length)

    def diptych_inputs(self, observations: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Mirrored diptychs [obs | obs] and right-half masks, float in [0, 1], as __call__ takes them."""
        r = self.resolution
        images = np.stack([make_diptych(o, None, r) for o in observations]).astype(np.float32) / 255.0
        masks = np.repeat(diptych_mask(r)[None, :, :, None], len(observations), axis=0)
        return images, masks

    def velocity(self, latents, sigma: float, cond, prompt_embeds, pooled, text_ids, img_ids) -> torch.Tensor:
        sigmas = torch.full((latents.shape[0],), sigma, device=self.device, dtype=latents.dtype)
        return predict_velocity(self.pipe.transformer, latents, sigmas, cond, prompt_embeds, pooled, text_ids, img_ids,
                                self.guidance_scale)

    def invert(self, clean: torch.Tensor, sigmas: torch.Tensor, *model_inputs) -> list[torch.Tensor]:
        """RF-Solver inversion from sigma=0 up the schedule; returns z at every schedule position.

        RF-Solver's second-order step z + h v + h^2/2 * dv/dsigma, with dv/dsigma estimated at the midpoint
        z + h/2 v, is algebraically the explicit midpoint rule z + h * v(z + h/2 v, sigma + h/2).
        """
        trajectory = [clean]
        for i in range(len(sigmas) - 1, 0, -1):
            sigma, h = float(sigmas[i]), float(sigmas[i - 1] - sigmas[i])
            z = trajectory[0]
            midpoint = z + 0.5 * h * self.velocity(z, sigma, *model_inputs)
            trajectory.insert(0, z + h * self.velocity(midpoint, sigma + 0.5 * h, *model_inputs))
        return trajectory

    @torch.no_grad()
    def generate(self, observations: list[np.ndarray], instructions: list[str], seeds: list[int]) -> list[np.ndarray]:
        """One goal per observation, uint8 at the observation's size. Each item's noise comes from its own seed."""
        if not len(observations) == len(instructions) == len(seeds):
            raise ValueError(f"got {len(observations)} observations, {len(instructions)} instructions, "
                             f"{len(seeds)} seeds; they must match")
        pipe, r, steps = self.pipe, self.resolution, self.schedule.steps
        images, masks = self.diptych_inputs(observations)
        image = pipe.image_processor.preprocess(images, height=r, width=2 * r)  # what __call__ computes
        mask = pipe.mask_processor.preprocess(masks, height=r, width=2 * r)
        vae_generators = lambda: [torch.Generator().manual_seed(s + 1) for s in seeds]  # noqa: E731
        cond = fill_condition(pipe, image, mask, vae_generators())
        prompt_embeds, pooled, text_ids = self.encode_prompts(instructions)
        img_ids = latent_image_ids(pipe, len(seeds), r, 2 * r)
        sigmas = sigma_schedule(pipe, steps, r, 2 * r)
        trajectory = self.invert(pack_latents(pipe, image), sigmas, cond, prompt_embeds, pooled, text_ids, img_ids)
        factor = pipe.vae_scale_factor
        goal_tokens = goal_token_mask(r // factor, 2 * r // factor).to(self.device)
        injection = StructureInjection(self.schedule, trajectory, goal_tokens)

        noise = torch.stack([torch.randn(trajectory[0].shape[1:], generator=torch.Generator().manual_seed(s))
                             for s in seeds]).to(self.device, self.dtype)
        latents = trajectory[0].clone()
        latents[:, goal_tokens] = noise[:, goal_tokens]
        latents = injection.blend(latents, 0)
        output = pipe(
            prompt_embeds=prompt_embeds, pooled_prompt_embeds=pooled, image=images, mask_image=masks,
            height=r, width=2 * r, num_inference_steps=steps, guidance_scale=self.guidance_scale,
            latents=latents, generator=vae_generators(), max_sequence_length=self.max_sequence_length,
            callback_on_step_end=injection, output_type="np",
        ).images
        self.last_injection = injection
        diptychs = (np.clip(output, 0, 1) * 255).round().astype(np.uint8)
        return [crop_goal(d, o.shape[0]) for d, o in zip(diptychs, observations)]


def load_pipeline(base: str | Path, dtype: str = "float32", lora_dir: str | Path | None = None,
                  cpu_offload: bool = False, device: str | None = None) -> FluxFillPipeline:
    """FluxFillPipeline.from_pretrained on a hub id or a local folder, with an optional LoRA folder."""
    if dtype not in DTYPES:
        raise ValueError(f"unknown dtype {dtype!r}; valid: {sorted(DTYPES)}")
    pipe = FluxFillPipeline.from_pretrained(str(base), torch_dtype=DTYPES[dtype])
    if lora_dir is not None:
        pipe.load_lora_weights(str(lora_dir), weight_name=LORA_WEIGHT_NAME)
    if cpu_offload:
        pipe.enable_model_cpu_offload()
    elif device is not None:
        pipe.to(device)
    for model in (pipe.text_encoder, pipe.text_encoder_2, pipe.vae, pipe.transformer):
        model.eval()
    pipe.set_progress_bar_config(disable=True)
    return pipe
