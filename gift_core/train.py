"""Training: `pretrain` (base policy, no goals) and `finetune` (GIFT or baseline), on cached features for
the mini families and on images through lerobot's own dataset and processors for the lerobot families
(`pretrain_lerobot`, `finetune_lerobot`).

Both run the same loop (`fit`): AdamW at a constant learning rate, a seeded batch order per epoch, seeded
head noise, and atomic, resumable checkpoints (`checkpoint-<step>/`, written to a temp folder and renamed).
A run stopped after k steps (`stop_after=k`, or a crash) and started again resumes to the same weights as
an uninterrupted run. The checkpoints live beside out_dir (`<out_dir>.checkpoints/`), not in it: DVC deletes a
stage's outputs before it reruns the stage, so a killed `dvc repro` resumes too. A checkpoint is resumed only by
the same run (`run_key`: the settings, the data and the starting weights); another run's is dropped. The
finished policy is saved with `save_pretrained` into `out_dir` itself, swapped in whole (`save_final`), and the
checkpoints go.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_model
from torch.nn.attention import SDPBackend, sdpa_kernel
from tqdm.auto import tqdm

from gift_core.atomic import replace_dir, write_file
from gift_core.config import TrainParams, VariantParams
from gift_core.data.episodes import Episode
from gift_core.features import FeatureCache, episode_arrays
from gift_core.hardware import resolve_precision
from gift_core.policies import MiniVLA, load_policy, make_policy
from gift_core.policies.base import WEIGHTS_NAME

CHECKPOINT_PREFIX = "checkpoint-"
TRAINER_STATE = "trainer_state.pt"
TRAIN_LOG = "train_log.json"


class FrameDataset:
    """Every frame of every episode as one sample: F_t, F_g (the episode's last frame), text, state, chunk."""

    def __init__(self, episodes: list[Episode], features: FeatureCache, chunk_size: int) -> None:
        features.check_matches(episodes)
        self.features = features
        lengths = features.episode_lengths.tolist()
        self.goal_index = torch.cat([torch.full((n,), features.goal_frame(e)) for e, n in enumerate(lengths)])
        self.text_index = torch.repeat_interleave(features.instruction_ids, features.episode_lengths)
        states, _ = episode_arrays(episodes)
        self.states = torch.from_numpy(states)
        self.actions = torch.cat([self.action_chunks(e.actions, chunk_size) for e in episodes])

    @staticmethod
    def action_chunks(actions: np.ndarray, chunk_size: int) -> torch.Tensor:
        """(T, A) -> (T, chunk, A): the actions from t on, padded with the episode's final (hold) action."""
        padded = np.concatenate([actions, np.repeat(actions[-1:], chunk_size - 1, axis=0)])
        return torch.from_numpy(np.stack([padded[t:t + chunk_size] for t in range(len(actions))]))

    def __len__(self) -> int:
        return len(self.states)

    def fingerprint(self) -> list:
        return checksum([self.states, self.actions, self.goal_index, self.text_index, self.features.image_features,
                         self.features.text_embeddings])

    def batch(self, index: torch.Tensor, use_goals: bool) -> dict[str, torch.Tensor]:
        batch = {"f_t": self.features.image_features[index].float(),
                 "text": self.features.text_embeddings[self.text_index[index]],
                 "state": self.states[index], "actions": self.actions[index]}
        if use_goals:
            batch["f_g"] = self.features.image_features[self.goal_index[index]].float()
        return batch


@dataclass
class TrainResult:
    directory: Path
    steps: int                     # optimiser steps done so far, over all epochs and calls
    total_steps: int
    steps_per_epoch: int
    finished: bool = False         # False when stopped early by `stop_after`
    losses: list[float] = field(default_factory=list)   # this call's losses
    seconds: float = 0.0           # wall time of this call's steps
    precision: str = "float32"     # the forward's precision, `auto` resolved on this machine

    @property
    def seconds_per_epoch(self) -> float:
        return self.seconds / len(self.losses) * self.steps_per_epoch if self.losses else float("nan")


def checksum(tensors) -> list:
    """Per tensor its float64 sum and absolute sum: any real change of the values changes them (cheap on any device)."""
    return [[float(t.double().sum()), float(t.double().abs().sum())] for t in tensors]


def run_key(policy: MiniVLA, data, **settings) -> str:
    """What a checkpoint must match to be resumed: the run's settings, its data and its starting weights."""
    weights = checksum(getattr(policy, "module", policy).state_dict().values())
    blob = json.dumps({**settings, "data": data.fingerprint(), "weights": weights}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def checkpoint_dir(out_dir: Path) -> Path:
    """Where fit keeps out_dir's checkpoints: beside it, outside what DVC deletes before a rerun."""
    return out_dir.with_name(out_dir.name + ".checkpoints")


def checkpoints(out_dir: Path) -> list[Path]:
    found = [p for p in out_dir.glob(f"{CHECKPOINT_PREFIX}*") if p.is_dir() and p.name[len(CHECKPOINT_PREFIX):].isdigit()]
    return sorted(found, key=lambda p: int(p.name[len(CHECKPOINT_PREFIX):]))


def save_checkpoint(out_dir: Path, policy: MiniVLA, optimizer: torch.optim.Optimizer,
                    noise: torch.Generator, step: int, losses: list[float], key: str = "") -> Path:
    """Write checkpoint-<step>/ atomically (gift_core.atomic.replace_dir) and drop the older ones."""
    final = out_dir / f"{CHECKPOINT_PREFIX}{step}"
    with replace_dir(final) as tmp:
        policy.save_pretrained(tmp)
        torch.save({"optimizer": optimizer.state_dict(), "noise": noise.get_state(), "step": step, "losses": losses,
                    "run_key": key}, tmp / TRAINER_STATE)
    for old in checkpoints(out_dir)[:-1]:
        shutil.rmtree(old)
    return final


def save_final(out_dir: Path, policy: MiniVLA, log: dict) -> None:
    """The finished policy and its log replace out_dir in one swap (gift_core.atomic.replace_dir), so a crash
    mid-save leaves out_dir as it was, checkpoints included (lerobot writes its files in place). What the run
    put there before training (a scratch build's tiny VLM, which the config names by path) is kept; the
    checkpoints, and any a crash left half-written, go."""
    with replace_dir(out_dir) as tmp:
        for kept in out_dir.iterdir():
            if not kept.name.startswith(CHECKPOINT_PREFIX):
                (shutil.copytree if kept.is_dir() else shutil.copy2)(kept, tmp / kept.name)
        policy.save_pretrained(tmp)
        write_file(tmp / TRAIN_LOG, json.dumps(log))


def load_checkpoint(checkpoint: Path, policy: MiniVLA, optimizer: torch.optim.Optimizer,
                    noise: torch.Generator, key: str = "") -> tuple[int, list[float]] | None:
    """Resume from `checkpoint` if it is of the run `key` (else None: nothing loaded)."""
    state = torch.load(checkpoint / TRAINER_STATE, weights_only=True)
    if state.get("run_key", "") != key:
        return None
    load_model(getattr(policy, "module", policy), str(checkpoint / WEIGHTS_NAME))   # a LeRobotVLA's module
    optimizer.load_state_dict(state["optimizer"])
    noise.set_state(state["noise"])
    return state["step"], list(state["losses"])


@contextlib.contextmanager
def autocast(device: str, precision: str):
    """The forward's precision: float32 as is, or bfloat16 autocast. On CPU attention then takes SDPA's math
    path (bf16 matmuls): the flash kernel's backward ran 8x slower in bf16 than in float32 (bench/train_speed.py)."""
    if precision == "float32":
        yield
        return
    with torch.autocast(device, dtype=torch.bfloat16), \
            (sdpa_kernel(SDPBackend.MATH) if device == "cpu" else contextlib.nullcontext()):
        yield


def epoch_order(n: int, seed: int, epoch: int) -> torch.Tensor:
    return torch.randperm(n, generator=torch.Generator().manual_seed(seed * 1_000_003 + epoch))


def fit(policy: MiniVLA, trainable: list[torch.nn.Parameter] | list[dict], data: FrameDataset, *, epochs: int,
        batch_size: int, steps: int | None = None, lr: float, out_dir: str | Path, use_goals: bool, seed: int = 0,
        checkpoint_every: int = 200, stop_after: int | None = None, progress: bool = False,
        precision: str = "float32", finalize=None) -> TrainResult:
    """Train `trainable` (the rest must already be frozen), resuming from out_dir's latest checkpoint.

    `trainable` is a list of parameters, or of torch parameter groups ({"params": [...], "lr": ...}) for groups
    at their own learning rate. `finalize(policy)`, when given, runs once training ends, before the final save
    (e.g. merging LoRA into the weights).

    The budget is `steps` optimiser steps when given, else `epochs` passes over the data. `precision="bfloat16"`
    runs the forward under torch.autocast (bf16 matmuls, on CPU and CUDA alike); weights, gradients and the
    optimiser state stay float32. `auto` is bfloat16 where the device has native bf16 (gift_core/hardware.py);
    the precision used is in the result and the train log, as it depends on the machine."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    groups = trainable if trainable and isinstance(trainable[0], dict) else [{"params": trainable}]
    trainable = [p for group in groups for p in group["params"]]
    optimizer = torch.optim.AdamW(groups, lr=lr, weight_decay=0.0)
    noise = torch.Generator().manual_seed(seed)
    steps_per_epoch = math.ceil(len(data) / batch_size)
    total = steps or epochs * steps_per_epoch
    step, losses = 0, []
    device = next(policy.parameters()).device.type
    precision = resolve_precision(precision, device)
    saved = checkpoint_dir(out_dir)
    key = run_key(policy, data, total=total, batch_size=batch_size, lr=lr, seed=seed, use_goals=use_goals,
                  precision=precision, trainable=[list(p.shape) for p in trainable],
                  **({"group_lrs": [g.get("lr", lr) for g in groups]} if len(groups) > 1 else {}))
    existing = checkpoints(saved)
    resumed = load_checkpoint(existing[-1], policy, optimizer, noise, key) if existing else None
    if resumed:
        step, losses = resumed
    elif saved.exists():   # another run's (other settings, data or starting weights): not resumed
        shutil.rmtree(saved)
    policy.train()
    result = TrainResult(out_dir, step, total, steps_per_epoch, precision=precision)
    bar = tqdm(total=total, initial=step, desc=f"train {out_dir.name}", disable=not progress)
    start = time.perf_counter()
    while step < total:
        if stop_after is not None and step >= stop_after:
            break
        epoch, within = divmod(step, steps_per_epoch)
        index = epoch_order(len(data), seed, epoch)[within * batch_size:(within + 1) * batch_size]
        with autocast(device, precision):
            loss = policy.compute_loss(data.batch(index, use_goals), noise)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trainable, 1.0)
        optimizer.step()
        step += 1
        losses.append(loss.item())
        result.losses.append(losses[-1])
        result.steps = step
        bar.update(1)
        bar.set_postfix(loss=f"{losses[-1]:.4f}")
        if step < total and (step % checkpoint_every == 0 or step == stop_after):
            save_checkpoint(saved, policy, optimizer, noise, step, losses, key)
    bar.close()
    result.seconds = time.perf_counter() - start
    if step >= total:
        log = {"steps": step, "epochs": epochs, "steps_per_epoch": steps_per_epoch, "samples": len(data),
               "precision": precision, "losses": losses, "final_loss": float(np.mean(losses[-steps_per_epoch:]))}
        save_final(out_dir, (finalize(policy) if finalize else policy).eval(), log)
        shutil.rmtree(saved, ignore_errors=True)
        result.finished = True
    return result


def pretrain(backbone: str, episodes: list[Episode], features: FeatureCache, params: TrainParams,
             out_dir: str | Path, seed: int = 0, policy_fields: dict | None = None,
             stop_after: int | None = None, progress: bool = True) -> TrainResult:
    """Train a base policy of `backbone` from scratch (encoders frozen, no goals): the stand-in checkpoint."""
    torch.manual_seed(seed)
    states, actions = episode_arrays(episodes)
    policy = make_policy(backbone, state_dim=states.shape[1], **(policy_fields or {}))
    policy.set_normalization(states, actions)
    data = FrameDataset(episodes, features, policy.config.chunk_size)
    return fit(policy, list(policy.parameters()), data, epochs=params.epochs, batch_size=params.batch_size,
               steps=params.steps, lr=params.lr, out_dir=out_dir, use_goals=False, seed=seed,
               checkpoint_every=params.checkpoint_every, stop_after=stop_after, progress=progress,
               precision=params.precision)


def make_variant(base: MiniVLA, variant: VariantParams) -> MiniVLA:
    """The policy a variant fine-tunes: GIFT (with injector) when variant.goal, else the base continued."""
    if variant.goal:
        return base.with_goal_injection(variant.semantic_contrast, variant.injection, variant.use_language)
    if not variant.use_language:
        raise ValueError("a variant without goal and without language has no task input")
    return base


def finetune(base_dir: str | Path, variant: VariantParams, episodes: list[Episode], features: FeatureCache,
             params: TrainParams, out_dir: str | Path, seed: int = 0, stop_after: int | None = None,
             progress: bool = True) -> TrainResult:
    """One GIFT (or baseline-continuation) run: train Proj_g, the injection layer and the action head only.

    Goals are the ground truth: each frame's F_g is the features of its episode's last frame.
    """
    torch.manual_seed(seed)   # the injector's init (cross-attention, FiLM: random); torch seeds CPU and CUDA alike
    policy = make_variant(load_policy(base_dir), variant)
    trainable = policy.freeze_for_finetune()
    data = FrameDataset(episodes, features, policy.config.chunk_size)
    return fit(policy, trainable, data, epochs=params.epochs, steps=params.steps, batch_size=params.batch_size,
               lr=params.lr, out_dir=out_dir, use_goals=variant.goal, seed=seed,
               checkpoint_every=params.checkpoint_every, stop_after=stop_after, progress=progress,
               precision=params.precision)


class LeRobotFrames:
    """Every frame of a LeRobot dataset's `episodes`, read by lerobot's LeRobotDataset with the policy config's
    delta indices (the action chunk; for GIFT also the episode's last frame, the goal) and put through the
    policy's preprocessor: what a real VLA trains on. Same `batch` interface as FrameDataset."""

    def __init__(self, root: str | Path, episodes: list[int], policy) -> None:
        from lerobot.datasets.factory import resolve_delta_timestamps
        from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

        repo_id = f"gift/{Path(root).name}"
        delta = resolve_delta_timestamps(policy.config, LeRobotDatasetMetadata(repo_id, root=root))
        self.dataset = LeRobotDataset(repo_id, root=root, episodes=sorted(episodes), delta_timestamps=delta)
        self.preprocessor = policy.preprocessor
        self.root, self.episodes = Path(root), sorted(episodes)

    def fingerprint(self) -> list:
        """The episodes and every file of the dataset (path, size, mtime): a rewritten dataset is another one."""
        files = [[str(f.relative_to(self.root)), f.stat().st_size, f.stat().st_mtime_ns]
                 for f in sorted(self.root.rglob("*")) if f.is_file()]
        return [self.episodes, files]

    def __len__(self) -> int:
        return len(self.dataset)

    def batch(self, index: torch.Tensor, use_goals: bool) -> dict:
        from torch.utils.data import default_collate

        return self.preprocessor(default_collate([self.dataset[i] for i in index.tolist()]))


def pretrain_lerobot(backbone: str, init: str, dataset_root: str | Path, episodes: list[int], params: TrainParams,
                     out_dir: str | Path, seed: int = 0, stop_after: int | None = None,
                     progress: bool = True) -> TrainResult:
    """The base policy of a lerobot backbone from `init` (scratch: a tiny VLM written into out_dir/tiny-vlm,
    trained whole; a checkpoint: lerobot's default fine-tuning set), trained on the benchmark's demos."""
    from gift_core.policies.lerobot_family import SCRATCH_TRAIN_FIELDS, build_base

    torch.manual_seed(seed)
    fields = SCRATCH_TRAIN_FIELDS if init == "scratch" else {}
    policy = build_base(backbone, init, dataset_root, Path(out_dir) / "tiny-vlm", fields)
    trainable = [p for p in policy.parameters() if p.requires_grad]
    return fit(policy, trainable, LeRobotFrames(dataset_root, episodes, policy), epochs=params.epochs,
               steps=params.steps, batch_size=params.batch_size, lr=params.lr, out_dir=out_dir, use_goals=False, seed=seed,
               checkpoint_every=params.checkpoint_every, stop_after=stop_after, progress=progress)


def finetune_lerobot(base_dir: str | Path, variant: VariantParams, dataset_root: str | Path, episodes: list[int],
                     params: TrainParams, out_dir: str | Path, seed: int = 0, stop_after: int | None = None,
                     progress: bool = True, lora: dict | None = None) -> TrainResult:
    """GIFT (the plugin's gift_<type> class converted from the base) or the baseline continuation of a lerobot
    base policy: Proj_g, ZeroConv and the action expert trained; goals are each episode's last frame. `lora`:
    the GIFT policy's lora_* fields (GiftLoraParams.gift_fields), e.g. LoRA on the action expert in its place."""
    from gift_core.policies.lerobot_family import LeRobotVLA, convert_to_gift

    if variant.injection != "zeroconv" or not variant.use_language:
        raise ValueError("lerobot backbones offer the zeroconv injection with language only; got "
                         f"injection={variant.injection!r}, use_language={variant.use_language}")
    torch.manual_seed(seed)   # Proj_g and anything else convert_to_gift initialises (CPU and CUDA)
    policy = (convert_to_gift(base_dir, semantic_contrast=variant.semantic_contrast, **(lora or {})) if variant.goal
              else LeRobotVLA.from_pretrained(base_dir))
    trainable = policy.freeze_for_finetune()
    return fit(policy, trainable, LeRobotFrames(dataset_root, episodes, policy), epochs=params.epochs,
               steps=params.steps, batch_size=params.batch_size, lr=params.lr, out_dir=out_dir, use_goals=variant.goal, seed=seed,
               checkpoint_every=params.checkpoint_every, stop_after=stop_after, progress=progress)
