"""The paper's in-context edit prompt (section 3.3)."""

from __future__ import annotations

PROMPT_TEMPLATE = (
    "A side-by-side image of the same scene: the left depicts the observation of our robot, while the right "
    "mirrors the left but the observation is obtained after completing the task specified by {instruction}."
)

# Token budget of the T5 slot. The template is about 45 CLIP-BPE tokens, so 77 leaves room for the instruction.
MAX_SEQUENCE_LENGTH = 77


def format_prompt(instruction: str) -> str:
    """Fill the template with one task instruction (stripped; a trailing period is dropped)."""
    text = instruction.strip().rstrip(".")
    if not text:
        raise ValueError(f"instruction must be non-empty, got {instruction!r}")
    return PROMPT_TEMPLATE.format(instruction=text)
