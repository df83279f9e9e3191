# bench: diagnostic: reads a finished pipeline or trains for long, so `make bench` skips it; run it by hand
"""How much object position the frozen MobileNetV2 feature maps carry (a diagnostic for issue 3).

Kernel-ridge probes, fitted on the first frames of `--train` tabletop `move_near` scenes (a cube and a
can on a jittered grid of slots) and scored on `--test` more, regress object positions from each
candidate F_t. Printed per feature map: the probe's
mean absolute error divided by that of predicting the train mean (1.0 = no usable position information).

    python bench/localization_probe.py [--train 320 --test 80]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
import torch.nn.functional as F

from gift_core.encoders import image_encoder
from gift_core.sim.registry import make_env

# name -> (how many of MobileNetV2's feature blocks, upsample the 128 px input x2 first)
FEATURE_MAPS = {"final 1280x4x4 (F_t)": (19, False), "stride-16 96x8x8": (14, False),
                "final at 256 px 1280x8x8": (19, True)}
TARGETS = {"centroid of the objects": lambda p: np.mean(p, 0),
           "leftmost object": lambda p: min(p, key=lambda v: v[0]),
           "object nearest the camera": lambda p: min(p, key=lambda v: v[1])}


def scenes(n: int) -> tuple[np.ndarray, list[list[np.ndarray]]]:
    env = make_env("tabletop", "move_near", "visual_matching", 128)
    images, positions = [], []
    try:
        for seed in range(n):
            obs, _ = env.reset(seed=seed)
            images.append(obs["image"])
            positions.append([env.object_pos(s)[:2].copy() for s in env.family.layout.objects])
    finally:
        env.close()
    return np.stack(images), positions


@torch.inference_mode()
def feature_map(images: np.ndarray, blocks: int, upsample: bool) -> np.ndarray:
    encoder = image_encoder()
    x = encoder.preprocess(torch.from_numpy(images))
    if upsample:
        x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
    return torch.cat([encoder.features[:blocks](x[i:i + 50]) for i in range(0, len(x), 50)]).flatten(1).numpy()


def probe_error_ratio(x: np.ndarray, y: np.ndarray, n_train: int, ridge: float = 1e3) -> float:
    mean, std = x[:n_train].mean(0), x[:n_train].std(0) + 1e-6
    x = (x - mean) / std
    x_train, x_test, y_train, y_test = x[:n_train], x[n_train:], y[:n_train], y[n_train:]
    gram = x_train @ x_train.T
    alpha = np.linalg.solve(gram + ridge * np.eye(len(gram)), y_train - y_train.mean(0))
    predicted = x_test @ x_train.T @ alpha + y_train.mean(0)
    return float(np.abs(predicted - y_test).mean() / np.abs(y_test - y_train.mean(0)).mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--train", type=int, default=320)
    parser.add_argument("--test", type=int, default=80)
    args = parser.parse_args()
    images, positions = scenes(args.train + args.test)
    print(f"probe error / mean-predictor error ({args.train} train, {args.test} test scenes; lower is better)")
    print(f"{'feature map':<28}" + "".join(f"{name:>28}" for name in TARGETS))
    for name, (blocks, upsample) in FEATURE_MAPS.items():
        x = feature_map(images, blocks, upsample)
        ratios = [probe_error_ratio(x, np.stack([target(p) for p in positions]), args.train) for target in TARGETS.values()]
        print(f"{name:<28}" + "".join(f"{r:>28.2f}" for r in ratios))


if __name__ == "__main__":
    main()
