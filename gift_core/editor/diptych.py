"""Diptych geometry: observation on the left panel, the goal (masked, to be filled) on the right."""

from __future__ import annotations

import numpy as np
import torch
from PIL import Image


def resize(image: np.ndarray, size: int) -> np.ndarray:
    """uint8 (H, W, 3) -> uint8 (size, size, 3), bicubic."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected a uint8 (H, W, 3) image, got {image.dtype} {image.shape}")
    if image.shape[:2] == (size, size):
        return image
    return np.asarray(Image.fromarray(image).resize((size, size), Image.BICUBIC))


def to_tensor(images: np.ndarray) -> torch.Tensor:
    """uint8 (B, H, W, 3) -> float (B, 3, H, W) in [-1, 1] (the VAE's range)."""
    return torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float() / 127.5 - 1.0


def to_uint8(images: torch.Tensor) -> np.ndarray:
    """float (B, 3, H, W) in [-1, 1] -> uint8 (B, H, W, 3)."""
    images = ((images.float().clamp(-1, 1) + 1.0) * 127.5).round().to(torch.uint8)
    return images.permute(0, 2, 3, 1).cpu().numpy()


def make_diptych(left: np.ndarray, right: np.ndarray | None, resolution: int) -> np.ndarray:
    """uint8 (r, 2r, 3): `left` | `right`, each resized to the panel side r. `right=None` mirrors `left`."""
    left = resize(left, resolution)
    right = left if right is None else resize(right, resolution)
    return np.concatenate([left, right], axis=1)


def diptych_mask(resolution: int) -> np.ndarray:
    """float32 (r, 2r): 1 over the right (goal) panel, which the Fill model repaints; 0 over the observation."""
    mask = np.zeros((resolution, 2 * resolution), dtype=np.float32)
    mask[:, resolution:] = 1.0
    return mask


def crop_goal(diptych: np.ndarray, out_size: int) -> np.ndarray:
    """The right panel of a uint8 (r, 2r, 3) diptych, resized back to the observation size."""
    height, width = diptych.shape[:2]
    if width != 2 * height:
        raise ValueError(f"a diptych is r x 2r, got {height} x {width}")
    return resize(np.ascontiguousarray(diptych[:, height:]), out_size)


def goal_token_mask(latent_height: int, latent_width: int) -> torch.Tensor:
    """bool (seq,): which packed 2x2 latent tokens lie in the right panel (row-major over the packed grid)."""
    rows, cols = latent_height // 2, latent_width // 2
    return (torch.arange(cols) >= cols // 2).repeat(rows)
