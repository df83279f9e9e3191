"""The paper's in-context edit prompt (section 3.3)."""

from __future__ import annotations

PROMPT_TEMPLATE = (
    "A side-by-side image of the same scene: the left depicts the observation of our robot, while the right "
    "mirrors the left but the observation is obtained after completing the task specified by {instruction}."
)

# FluxFillPipeline's default T5 budget (FLUX.1's). The CLIP slot is always cut at CLIP's own 77 by the pipeline.
FLUX_T5_MAX_LENGTH = 512


def t5_budget(pipe) -> int:
    """Token budget of the pipeline's T5 slot: its tokenizer's own model_max_length, at most FLUX's 512.
    The template alone is about 45 tokens and the instruction comes last, so a short budget cuts it first."""
    return min(pipe.tokenizer_2.model_max_length, FLUX_T5_MAX_LENGTH)


def format_prompt(instruction: str) -> str:
    """Fill the template with one task instruction (stripped; a trailing period is dropped)."""
    text = instruction.strip().rstrip(".")
    if not text:
        raise ValueError(f"instruction must be non-empty, got {instruction!r}")
    return PROMPT_TEMPLATE.format(instruction=text)
