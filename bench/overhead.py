"""The paper's computational-overhead table (appendix, Table "overhead") for each embedded backbone.

Per family: parameters (base + GIFT extra, frozen encoders included), trainable parameters, per-step
policy latency of base vs GIFT measured side by side (interleaved; F_g cached once per episode), peak
memory of an inference process (VmHWM of a fresh spawned process running 12 rollout steps), and the time of a
GIFT fine-tune step (cached frozen features) against a full fine-tune step of the same backbone
(encoder unfrozen, images through it), both scaled to one epoch of the embedded dataset.

    python bench/overhead.py [--families mini-cogact ...] [--rounds 30] [--lerobot smolvla pi05 pi0]
                             [--full-size smolvla pi05]
Prints a table and writes bench/out/overhead.json. Ratios, not assertions.

`--full-size` builds lerobot's default SmolVLA and π0.5 at full size on the meta device (no weights, no download,
seconds; gift_core.policies.lerobot_family.build_full_size) and counts, for base and GIFT: parameters, what GIFT
adds, what it trains, and the bf16 weight memory (each parameter's bytes as built in bf16). π0.5 twice: with the
paper profile's LoRA on the action expert (finetune.lora.pi05), and with the plugin's default (the whole expert).

`--lerobot` adds the real-class backbones (lerobot's SmolVLAPolicy, and on lerobot >= 0.6 PI05Policy and
PI0Policy; tiny offline builds, random weights): per-step latency of base vs GIFT (one action chunk:
preprocess, VLM prefix, 10 flow steps, postprocess; F_g cached once per episode), interleaved ABBA.
"""

from __future__ import annotations

import argparse
import copy
import json
import multiprocessing
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from gift_core.encoders import encode_images, encode_texts, image_encoder, text_encoder
from gift_core.policies import POLICIES, make_policy
from gift_core.sim.base import EpisodeSpec
from gift_core.sim.rollout import run_expert

EPOCH_FRAMES = 189 * 42   # the embedded train split: ~189 episodes of ~42 frames (7 families x 27)
TRAIN_BATCH = 32


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def demo_frames() -> tuple[np.ndarray, np.ndarray, str, np.ndarray]:
    episode = run_expert(EpisodeSpec("tabletop", "put_on", "visual_matching", 0))
    return episode.images, episode.states, episode.instruction, episode.actions


def policies(family: str, state_dim: int):
    torch.manual_seed(0)
    base = make_policy(family, state_dim=state_dim).eval()
    gift = base.with_goal_injection().eval()
    torch.nn.init.normal_(gift.injector.zero_conv.weight, std=0.02)   # a trained-looking goal path
    return base, gift


def step_latency(base, gift, images, states, instruction, goal, rounds: int) -> tuple[float, float]:
    """Median ms of one policy step (encode o_t + trunk + head), base and GIFT interleaved (ABBA order)."""
    text, f_g = encode_texts([instruction]), encode_images(goal[None])
    times = {"base": [], "gift": []}
    for i in range(rounds + 3):
        image, state = images[i % len(images)][None], torch.from_numpy(states[i % len(states)])[None]
        pair = [("base", base, None), ("gift", gift, f_g)]
        for name, policy, goal_features in (pair if i % 2 else pair[::-1]):
            start = time.perf_counter()
            with torch.inference_mode():
                policy.predict_chunk(encode_images(image), text, state, goal_features, torch.Generator().manual_seed(i))
            if i >= 3:   # warm-up rounds
                times[name].append(time.perf_counter() - start)
    return 1000 * statistics.median(times["base"]), 1000 * statistics.median(times["gift"])


def _peak_memory_mb(family: str, goal: bool, images: np.ndarray, states: np.ndarray, instruction: str) -> float:
    torch.set_num_threads(1)
    base, gift = policies(family, states.shape[1])
    policy = gift if goal else base
    policy.reset_episode(instruction, images[-1] if goal else None)
    for t in range(12):
        policy.act({"image": images[t], "state": states[t]})
    # VmHWM (not ru_maxrss, which a spawned child inherits from its parent's image across exec)
    status = Path("/proc/self/status").read_text().splitlines()
    return next(int(line.split()[1]) for line in status if line.startswith("VmHWM")) / 1024


def peak_memory(family: str, images: np.ndarray, states: np.ndarray, instruction: str) -> tuple[float, float]:
    """Peak resident memory (MB) of a fresh process running 12 rollout steps, base then GIFT."""
    with multiprocessing.get_context("spawn").Pool(1, maxtasksperchild=1) as pool:
        return tuple(pool.apply(_peak_memory_mb, (family, goal, images[:13], states[:13], instruction))
                     for goal in (False, True))


def train_step_seconds(gift, images, states, actions, instruction, steps: int) -> tuple[float, float, float]:
    """Seconds per step: GIFT on cached features, full fine-tune (encoder unfrozen), and encoding one batch."""
    index = torch.arange(TRAIN_BATCH) % len(images)
    batch_images = torch.from_numpy(images[index.numpy()])
    goal_images = torch.from_numpy(images[-1:]).expand(TRAIN_BATCH, -1, -1, -1)
    chunk = gift.config.chunk_size
    padded = np.concatenate([actions, np.repeat(actions[-1:], chunk, 0)])
    batch = {"text": encode_texts([instruction]).clone().expand(TRAIN_BATCH, -1), "state": torch.from_numpy(states[index.numpy()]),
             "actions": torch.from_numpy(np.stack([padded[t:t + chunk] for t in index.tolist()]))}
    start = time.perf_counter()
    cached = {"f_t": encode_images(images[index.numpy()]).clone(),
              "f_g": encode_images(images[-1:]).clone().expand(TRAIN_BATCH, -1, -1, -1)}
    encode_seconds = time.perf_counter() - start

    lite = copy.deepcopy(gift).train()
    lite_optimizer = torch.optim.AdamW(lite.freeze_for_finetune(), lr=1e-4)
    full, encoder = copy.deepcopy(gift).train().requires_grad_(True), copy.deepcopy(image_encoder()).train().requires_grad_(True)
    full_optimizer = torch.optim.AdamW([*full.parameters(), *encoder.parameters()], lr=1e-4)
    times = {"gift": [], "full": []}
    for i in range(steps + 1):
        for name in ("gift", "full"):
            start = time.perf_counter()
            if name == "gift":
                loss, optimizer = lite.compute_loss({**batch, **cached}, torch.Generator().manual_seed(i)), lite_optimizer
            else:
                features = {"f_t": encoder(batch_images), "f_g": encoder(goal_images)}
                loss, optimizer = full.compute_loss({**batch, **features}, torch.Generator().manual_seed(i)), full_optimizer
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            if i:   # the first round warms up
                times[name].append(time.perf_counter() - start)
    return statistics.median(times["gift"]), statistics.median(times["full"]), encode_seconds


def lerobot_step_latency(backbone: str, rounds: int) -> dict:
    """Median ms per action chunk of a tiny lerobot base and its GIFT (ZeroConv moved off zero), ABBA."""
    import tempfile

    from gift_core.data.dataset import write_dataset
    from gift_core.data.format import IMAGE_KEY, STATE_KEY
    from gift_core.policies.lerobot_family import build_base, convert_to_gift, image_tensor

    episode = run_expert(EpisodeSpec("tabletop", "put_on", "visual_matching", 0))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "demos"
        write_dataset([episode], root, repo_id="gift/bench", image_size=episode.images.shape[1],
                      state_dim=episode.states.shape[1])
        torch.manual_seed(0)
        base = build_base(backbone, "scratch", root, Path(tmp) / "vlm").eval()
        gift = convert_to_gift(base.save_pretrained(Path(tmp) / "base")).eval()
        torch.nn.init.normal_(gift.module.model.gift.zero_conv.weight, std=0.02)   # a trained-looking goal path
        gift.module.reset(goal=image_tensor(episode.goal_image)[None])              # F_g, once per episode
        config, times = base.config, {"base": [], "gift": []}
        for i in range(rounds + 3):
            t = i % len(episode)
            frame = {IMAGE_KEY: image_tensor(episode.images[t]), STATE_KEY: torch.from_numpy(episode.states[t]),
                     "task": episode.instruction}
            noise = torch.randn(1, config.chunk_size, config.max_action_dim, generator=torch.Generator().manual_seed(i))
            pair = [("base", base), ("gift", gift)]
            for name, policy in (pair if i % 2 else pair[::-1]):
                start = time.perf_counter()
                with torch.inference_mode():
                    policy.postprocessor(policy.module.predict_action_chunk(policy.preprocessor(dict(frame)), noise=noise))
                if i >= 3:
                    times[name].append(time.perf_counter() - start)
        base_ms, gift_ms = (1000 * statistics.median(times[k]) for k in ("base", "gift"))
        extra = sum(p.numel() for p in gift.module.model.gift.parameters())
        return {"family": backbone, "class": type(base.module).__name__, "params_base": count(base.module),
                "params_gift_extra": extra,
                "trainable": sum(p.numel() for g in gift.gift_parameter_groups().values() for p in g),
                "step_ms_base": base_ms, "step_ms_gift": gift_ms, "latency_ratio": gift_ms / base_ms}


def full_size_rows(policy_type: str, vlm_dir: Path) -> list[dict]:
    """Parameter counts and bf16 weight memory of a full-size base and its GIFT (meta device: nothing allocated)."""
    from gift_core.config import load_params
    from gift_core.policies.lerobot_family import build_full_size

    def size(module) -> tuple[int, int]:
        return count(module), sum(p.numel() * p.element_size() for p in module.parameters())

    base_params, base_bytes = size(build_full_size(policy_type, vlm_dir, gift=False))
    lora = load_params(Path("params.yaml"), "paper").finetune.lora.get(policy_type)
    recipes = {"paper profile (LoRA on the expert)": lora.gift_fields()} if lora else {}
    rows = []
    for recipe, fields in {**recipes, "plugin default (whole expert)": {}}.items():
        gift = build_full_size(policy_type, vlm_dir, **fields)
        params, weight_bytes = size(gift)
        groups = {name: sum(p.numel() for p in group) for name, group in gift.gift_parameter_groups().items()}
        rows.append({"family": policy_type, "recipe": recipe, "full_size": True, "params_base": base_params,
                     "params_gift_extra": params - base_params, "trainable": sum(groups.values()),
                     "trainable_groups": groups, "weights_gib_base": base_bytes / 2**30,
                     "weights_gib_gift": weight_bytes / 2**30})
    return rows


def lerobot_backbones() -> list[str]:
    """smolvla, and pi05 / pi0 where this lerobot runs them (>= 0.6)."""
    from lerobot_policy_gift import PI_FAMILIES

    return ["smolvla", *(["pi05", "pi0"] if PI_FAMILIES else [])]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--families", nargs="*", default=sorted(POLICIES), choices=sorted(POLICIES))
    parser.add_argument("--rounds", type=int, default=60, help="interleaved latency measurements per family")
    parser.add_argument("--train-steps", type=int, default=2, help="timed training steps per kind and family")
    parser.add_argument("--lerobot", nargs="*", default=lerobot_backbones(), help="real-class backbones (tiny, CPU)")
    parser.add_argument("--full-size", nargs="*", default=["smolvla", "pi05"], choices=["smolvla", "pi05", "pi0"],
                        help="lerobot defaults at full size on the meta device: counts and bf16 weight memory")
    parser.add_argument("--out", type=Path, default=Path("bench/out/overhead.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)   # as every evaluation worker runs

    images, states, instruction, actions = demo_frames()
    encoders = count(image_encoder()) + count(text_encoder())
    steps_per_epoch = -(-EPOCH_FRAMES // TRAIN_BATCH)
    rows = []
    for family in args.families:
        base, gift = policies(family, states.shape[1])
        base_ms, gift_ms = step_latency(base, gift, images, states, instruction, images[-1], args.rounds)
        base_mb, gift_mb = peak_memory(family, images, states, instruction)
        gift_s, full_s, encode_s = train_step_seconds(gift, images, states, actions, instruction, args.train_steps)
        rows.append({
            "family": family, "params_base": count(base) + encoders, "params_gift_extra": count(gift.injector),
            "trainable": sum(p.numel() for g in gift.gift_parameter_groups().values() for p in g),
            "step_ms_base": base_ms, "step_ms_gift": gift_ms, "latency_ratio": gift_ms / base_ms,
            "peak_mb_base": base_mb, "peak_mb_gift": gift_mb,
            "epoch_s_gift_cached": gift_s * steps_per_epoch, "epoch_s_gift_with_encoding": (gift_s + encode_s) * steps_per_epoch,
            "epoch_s_full": full_s * steps_per_epoch,
            "epoch_ratio_cached": gift_s / full_s, "epoch_ratio_with_encoding": (gift_s + encode_s) / full_s,
        })

    header = (f"{'model':<13}{'params':>17}{'trainable':>11}{'step ms (B / G)':>18}{'ratio':>7}"
              f"{'peak MB (B / G)':>21}{'epoch s: GIFT / +enc / full':>30}{'ratio (+enc)':>15}")
    print(f"CPU threads: {torch.get_num_threads()}, epoch = {EPOCH_FRAMES} frames, batch {TRAIN_BATCH}")
    print(header)
    for r in rows:
        params = f"{r['params_base'] / 1e6:.2f}M+{r['params_gift_extra'] / 1e6:.2f}M"
        print(f"{r['family']:<13}{params:>17}{r['trainable'] / 1e6:>10.2f}M"
              f"{r['step_ms_base']:>9.1f} / {r['step_ms_gift']:<6.1f}{r['latency_ratio']:>7.3f}"
              f"{r['peak_mb_base']:>12.0f} / {r['peak_mb_gift']:<6.0f}"
              f"{r['epoch_s_gift_cached']:>12.0f} / {r['epoch_s_gift_with_encoding']:.0f} / {r['epoch_s_full']:<6.0f}"
              f"{r['epoch_ratio_cached']:>7.3f} ({r['epoch_ratio_with_encoding']:.3f})")
    for backbone in args.lerobot:
        r = lerobot_step_latency(backbone, args.rounds)
        rows.append(r)
        print(f"{r['family']:<13}{r['params_base'] / 1e6:>10.2f}M+{r['params_gift_extra'] / 1e6:.3f}M"
              f"{r['trainable'] / 1e6:>10.2f}M{r['step_ms_base']:>9.1f} / {r['step_ms_gift']:<6.1f}"
              f"{r['latency_ratio']:>7.3f}   (lerobot {r['class']}, tiny; per action chunk)")
    if args.full_size:
        import tempfile

        print(f"\n{'full size (meta)':<18}{'recipe':<38}{'params':>16}{'trainable':>11}{'bf16 weights GiB (B / G)':>27}"
              "   trainable by group")
        with tempfile.TemporaryDirectory() as vlm_dir:
            for policy_type in args.full_size:
                for r in full_size_rows(policy_type, Path(vlm_dir)):
                    rows.append(r)
                    groups = ", ".join(f"{k} {v / 1e6:.2f}M" for k, v in r["trainable_groups"].items())
                    print(f"{r['family']:<18}{r['recipe']:<38}{r['params_base'] / 1e9:>7.3f}B"
                          f"+{r['params_gift_extra'] / 1e6:.2f}M{r['trainable'] / 1e6:>10.2f}M"
                          f"{r['weights_gib_base']:>14.2f} / {r['weights_gib_gift']:<10.2f}"
                          f"   {groups}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
