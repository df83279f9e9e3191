"""Multi-candidate goal filtering (GHIL-Glue style; the paper has none): K candidate goals per episode at
different seeds, and the one a scorer ranks best is kept (the `ours_filtered` goal source).

The scorer is a small MLP on frozen features, trained on the editor's TRAINING triples only: it tells a real
(first frame, goal, instruction) triple from two kinds of mismatch, the goal of another training triple of
the same task (the scene is not this episode's) and the first frame itself as the goal (nothing was done,
the embedded editor's failure mode). Its inputs are the MobileNetV2 feature maps of gift_core.encoders
average-pooled to POOL x POOL (first, goal, goal - first) and the instruction's sentence embedding.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from torch import nn

from gift_core.atomic import replace_dir
from gift_core.editor.io import file_sha256

POOL = 4                          # feature maps pooled to POOL x POOL cells: where things are, coarsely
SCORER_WEIGHTS, SCORER_CONFIG = "scorer.safetensors", "scorer.json"


def pooled_features(images: np.ndarray) -> torch.Tensor:
    from gift_core.encoders import encode_images

    return F.adaptive_avg_pool2d(encode_images(images), POOL).flatten(1)


class GoalScorer(nn.Module):
    """logit that (first, goal, instruction) is a real triple; inputs standardised by the training statistics."""

    def __init__(self, image_dim: int, text_dim: int, hidden: int):
        super().__init__()
        self.config = {"image_dim": image_dim, "text_dim": text_dim, "hidden": hidden}
        width = 3 * image_dim + text_dim
        self.net = nn.Sequential(nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, 1))
        self.register_buffer("mean", torch.zeros(width))
        self.register_buffer("std", torch.ones(width))

    @staticmethod
    def inputs(first: torch.Tensor, goal: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        return torch.cat([first, goal, goal - first, text], dim=1)

    def forward(self, first: torch.Tensor, goal: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        return self.net((self.inputs(first, goal, text) - self.mean) / self.std).squeeze(-1)


def mismatched_goals(tasks: list[str], rng: np.random.Generator) -> list[int]:
    """For each triple, another triple of the same task (of any task when alone in its task)."""
    partners = []
    for i, task in enumerate(tasks):
        pool = [j for j, t in enumerate(tasks) if t == task and j != i] or [j for j in range(len(tasks)) if j != i]
        partners.append(int(pool[rng.integers(len(pool))]))
    return partners


def train_scorer(first: np.ndarray, last: np.ndarray, instructions: list[str], tasks: list[str], hidden: int,
                 steps: int, lr: float, seed: int = 0) -> tuple[GoalScorer, dict]:
    """Fit the scorer on training triples: real (label 1) against a same-task goal of another triple and the
    first frame as the goal (label 0), full batch, AdamW, a fresh mismatch draw every step."""
    from gift_core.encoders import encode_texts

    if len(first) < 2:
        raise ValueError("the goal scorer needs at least two training triples")
    start = time.perf_counter()
    f, g = pooled_features(first), pooled_features(last)
    text = encode_texts(instructions).float()
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    scorer = GoalScorer(f.shape[1], text.shape[1], hidden)
    everything = scorer.inputs(torch.cat([f, f, f]), torch.cat([g, g, f]), torch.cat([text, text, text]))
    scorer.mean.copy_(everything.mean(0))
    scorer.std.copy_(everything.std(0) + 1e-4)
    optimizer = torch.optim.AdamW(scorer.parameters(), lr=lr, weight_decay=1e-2)
    labels = torch.cat([torch.ones(len(f)), torch.zeros(2 * len(f))])
    for _ in range(steps):
        other = torch.as_tensor(mismatched_goals(tasks, rng))
        logits = scorer(torch.cat([f, f, f]), torch.cat([g, g[other], f]), torch.cat([text, text, text]))
        loss = F.binary_cross_entropy_with_logits(logits, labels, pos_weight=torch.tensor(2.0))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    scorer.eval()
    with torch.no_grad():
        other = torch.as_tensor(mismatched_goals(tasks, np.random.default_rng(seed + 1)))
        real, swapped, unedited = scorer(f, g, text), scorer(f, g[other], text), scorer(f, f, text)
    return scorer, {"loss": loss.item(), "n_triples": len(f), "seconds": time.perf_counter() - start,
                    "ranks_real_over_swapped": float((real > swapped).float().mean()),
                    "ranks_real_over_unedited": float((real > unedited).float().mean())}


def save_scorer(scorer: GoalScorer, out_dir: str | Path) -> Path:
    with replace_dir(Path(out_dir)) as partial:
        save_file({k: v.contiguous() for k, v in scorer.state_dict().items()}, str(partial / SCORER_WEIGHTS))
        (partial / SCORER_CONFIG).write_text(json.dumps({**scorer.config, "pool": POOL}, sort_keys=True))
    return Path(out_dir) / SCORER_WEIGHTS


def load_scorer(folder: str | Path) -> tuple[GoalScorer, str]:
    """The scorer and its digest (the weights' sha256 and its config: part of ours_filtered's cache key)."""
    folder = Path(folder)
    if not (folder / SCORER_WEIGHTS).exists():
        raise FileNotFoundError(f"no goal scorer in {folder} (run the goal_scorer stage)")
    config = json.loads((folder / SCORER_CONFIG).read_text())
    if config.pop("pool") != POOL:
        raise ValueError(f"scorer in {folder} pools to a different grid than POOL={POOL}")
    scorer = GoalScorer(**config)
    scorer.load_state_dict(load_file(str(folder / SCORER_WEIGHTS)))
    return scorer.eval(), file_sha256(folder / SCORER_WEIGHTS)


@torch.no_grad()
def score_candidates(scorer: GoalScorer, observations: np.ndarray, candidates: np.ndarray,
                     instructions: list[str]) -> np.ndarray:
    """(N, K) scores of uint8 candidates (N, K, H, W, 3) for observations (N, H, W, 3)."""
    from gift_core.encoders import encode_texts

    n, k = candidates.shape[:2]
    first = pooled_features(observations).repeat_interleave(k, dim=0)
    text = encode_texts(instructions).float().repeat_interleave(k, dim=0)
    goal = pooled_features(candidates.reshape(n * k, *candidates.shape[2:]))
    return scorer(first, goal, text).reshape(n, k).numpy()


def best_candidates(candidates: np.ndarray, scores: np.ndarray) -> list[np.ndarray]:
    """Per episode the candidate with the highest score (the first on a tie)."""
    return [candidates[i, int(np.argmax(scores[i]))] for i in range(len(candidates))]


def candidate_seeds(seed: int, k: int) -> list[int]:
    """K distinct noise seeds per goal, a function of the goal's own seed."""
    return [int(s) for s in np.random.default_rng(seed).integers(0, 2**31 - 1, size=k)]
