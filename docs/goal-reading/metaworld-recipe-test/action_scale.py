"""Does a training run's GIFT move less than the demonstrations? On the held-out split of one task, with the true
goal, each frame's first predicted action against the demonstrated one, on the position dims (xyz, normalised
action space): speed = |predicted| / |demonstrated| (mean over frames, with a bootstrap interval over episodes)
and the projection predicted . demonstrated / |demonstrated|^2. A run slower in closed loop with equal per-frame
error would show speed < 1 where the others do not.
`python action_scale.py REPO TASK BACKBONE POLICY [POLICY ...]` (REPO: a pipeline repo with data/ and models/)."""
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from gift_core import paths  # noqa: E402
from gift_core.data.dataset import load_episodes  # noqa: E402
from gift_core.data.split import read_manifest  # noqa: E402
from gift_core.features import encode_episodes  # noqa: E402
from gift_core.policies import load_policy  # noqa: E402
from gift_core.train import FrameDataset  # noqa: E402

repo, task, backbone, policies = Path(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4:]
benchmark = "metaworld"
held_out = read_manifest(repo / paths.split_dir(benchmark))["eval"]
episodes = [e for e in load_episodes(repo / paths.dataset_dir(benchmark), held_out) if e.task == task]
features = encode_episodes(episodes)
owner = np.repeat(np.arange(len(episodes)), features.episode_lengths.numpy())
print(f"{task}: {len(episodes)} held-out episodes, {len(owner)} frames; xyz of each frame's first action")
measured = {}
for name in policies:
    policy = load_policy(repo / paths.policy_dir(benchmark, backbone, name)).eval()
    data = FrameDataset(episodes, features, policy.config.chunk_size)
    noise = torch.Generator().manual_seed(0)
    predicted, target = [], []
    with torch.no_grad():
        for start in range(0, len(data), 256):
            batch = data.batch(torch.arange(start, min(start + 256, len(data))), use_goals=True)
            chunk = policy.predict_chunk(batch["f_t"], batch["text"], batch["state"], batch["f_g"].float(), noise)
            predicted.append(policy.normalize_actions(chunk)[:, 0, :3])
            target.append(policy.normalize_actions(batch["actions"]).clamp(-1, 1)[:, 0, :3])
    predicted, target = torch.cat(predicted).numpy(), torch.cat(target).numpy()
    norm = np.linalg.norm(target, axis=1)
    keep = norm > 1e-3   # frames where the demonstration moves (the same frames for every policy)
    measured[name] = {"speed": np.linalg.norm(predicted, axis=1)[keep] / norm[keep],
                      "projection": (predicted * target).sum(axis=1)[keep] / norm[keep] ** 2}
    episodes_kept = owner[keep]

rng = np.random.default_rng(0)
draws = [rng.choice(len(episodes), len(episodes)) for _ in range(2000)]   # episodes resampled, paired across policies
weights = [np.bincount(d, minlength=len(episodes))[episodes_kept] for d in draws]


def interval(values):
    means = [np.average(values, weights=w) for w in weights]
    return f"{values.mean():+.3f} [{np.percentile(means, 2.5):+.3f}, {np.percentile(means, 97.5):+.3f}]"


first = policies[0]
print(f"| policy | speed |pred| / |demo| | projection pred.demo / |demo|^2 | speed - {first}'s | projection - {first}'s |")
print("| --- | --- | --- | --- | --- |")
for name, m in measured.items():
    print(f"| {name} | {interval(m['speed'])} | {interval(m['projection'])} | "
          f"{interval(m['speed'] - measured[first]['speed'])} | "
          f"{interval(m['projection'] - measured[first]['projection'])} |")
