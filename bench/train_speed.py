"""Training speed per backbone, bfloat16 autocast vs float32 (`--threads 1`) or 1 vs 2 torch threads
(`--precisions float32 --threads 1 2`): the pipeline's `fit` loop (AdamW, clipping, no checkpoints) at the
pipeline's shapes, pretrain (whole policy, batch 64) and GIFT fine-tune (Proj_g, ZeroConv and head, batch 32).

Every configuration runs in this process, from the same initial weights and seeds, interleaved (ABBA
rounds, each round a fresh run of --steps steps), so machine load hits all alike.
The data are synthetic features of the cached features' shapes whose actions depend on them (the speed
depends on shapes only; the loss shows both precisions learn alike). Prints steps/s per configuration, its
ratio to the first one and the mean loss of each run's last 20 steps; asserts nothing.

    python bench/train_speed.py [--families mini-cogact ...] [--steps 60] [--rounds 2]
                                [--precisions float32 bfloat16] [--threads 1 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import torch

from gift_core.encoders import FEATURE_SHAPE, TEXT_DIM
from gift_core.policies import POLICIES, make_policy
from gift_core.train import checksum, fit

STATE_DIM = 7


class SyntheticFrames:
    """`fit`'s data interface: F_t, F_g, text, state and an action chunk that depends on F_t and the state."""

    def __init__(self, n: int, chunk: int, seed: int = 0) -> None:
        g = torch.Generator().manual_seed(seed)
        self.f_t = 6 * torch.rand(n, *FEATURE_SHAPE, generator=g)
        self.f_g = 6 * torch.rand(n, *FEATURE_SHAPE, generator=g)
        self.text = torch.randn(n, TEXT_DIM, generator=g)
        self.state = torch.randn(n, STATE_DIM, generator=g)
        mixing = torch.randn(FEATURE_SHAPE[0] + STATE_DIM, chunk * 7, generator=g) / 10
        pooled = torch.cat([self.f_t.mean((2, 3)) - 3, self.state], dim=1)
        self.actions = torch.tanh(pooled @ mixing).view(n, chunk, 7)

    def __len__(self) -> int:
        return len(self.state)

    def fingerprint(self) -> list:   # fit's run key
        return checksum([self.f_t, self.f_g, self.text, self.state, self.actions])

    def batch(self, index: torch.Tensor, use_goals: bool) -> dict[str, torch.Tensor]:
        batch = {"f_t": self.f_t[index], "text": self.text[index], "state": self.state[index],
                 "actions": self.actions[index]}
        if use_goals:
            batch["f_g"] = self.f_g[index]
        return batch


def run(family: str, mode: str, precision: str, steps: int) -> tuple[float, float]:
    """(seconds, mean loss of the last 20 steps) of one fresh `fit` of `steps` steps."""
    torch.manual_seed(0)
    policy = make_policy(family, state_dim=STATE_DIM)
    data = SyntheticFrames(2048, policy.config.chunk_size)
    if mode == "finetune":
        policy = policy.with_goal_injection()
        trainable, batch_size = policy.freeze_for_finetune(), 32
    else:
        trainable, batch_size = list(policy.parameters()), 64
    with tempfile.TemporaryDirectory() as out:
        result = fit(policy, trainable, data, epochs=1, steps=steps, batch_size=batch_size, lr=3e-4, out_dir=out,
                     use_goals=mode == "finetune", checkpoint_every=10**9, precision=precision)
    tail = result.losses[-20:]
    return result.seconds, sum(tail) / len(tail)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--families", nargs="+", default=[f for f in POLICIES if f.startswith("mini-")])
    parser.add_argument("--modes", nargs="+", default=["pretrain", "finetune"])
    parser.add_argument("--steps", type=int, default=60, help="optimiser steps per run")
    parser.add_argument("--rounds", type=int, default=2, help="ABBA rounds (each runs every configuration)")
    parser.add_argument("--precisions", nargs="+", default=["float32", "bfloat16"])
    parser.add_argument("--threads", nargs="+", type=int, default=[1])
    args = parser.parse_args()
    configs = [(p, t) for t in args.threads for p in args.precisions]
    names = [f"{p[:4].replace('floa', 'fp32').replace('bflo', 'bf16')}/{t}t" for p, t in configs]
    print(f"{args.steps} steps x {args.rounds} rounds per configuration, ABBA; ratio = steps/s over {names[0]}'s")
    print(f"{'family':13s} {'mode':9s} " + " ".join(f"{n + ' st/s':>12s} {'ratio':>6s} {'loss':>7s}" for n in names))
    for family in args.families:
        for mode in args.modes:
            run(family, mode, args.precisions[-1], 3)   # warm-up: kernels and allocator
            seconds, loss = [0.0] * len(configs), [0.0] * len(configs)
            for r in range(args.rounds):
                for i in (range(len(configs)) if r % 2 == 0 else reversed(range(len(configs)))):
                    torch.set_num_threads(configs[i][1])
                    took, loss[i] = run(family, mode, configs[i][0], args.steps)
                    seconds[i] += took
            rate = [args.rounds * args.steps / s for s in seconds]
            print(f"{family:13s} {mode:9s} " + " ".join(f"{r:12.2f} {r / rate[0]:6.2f} {l:7.4f}"
                                                      for r, l in zip(rate, loss)), flush=True)


if __name__ == "__main__":
    main()
