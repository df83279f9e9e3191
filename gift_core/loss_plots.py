"""Training loss curves overlaid in one matplotlib figure (PNG: DVC shows it as an image plot, offline)."""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from gift_core.atomic import write_file  # noqa: E402


def read_curve(path: Path) -> tuple[list[int], list[float]]:
    """A (step, loss) CSV as written by the training stages."""
    with Path(path).open() as handle:
        rows = list(csv.DictReader(handle))
    return [int(r["step"]) for r in rows], [float(r["loss"]) for r in rows]


def overlay(curves: dict[str, Path], out: Path, title: str) -> Path | None:
    """One line per label (curves that exist); a log loss axis, so fine-tunes and pretraining both read."""
    found = {label: read_curve(path) for label, path in curves.items() if Path(path).exists()}
    if not found:
        return None
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for label, (steps, losses) in found.items():
        ax.plot(steps, losses, label=label, linewidth=1.2)
    ax.set(title=title, xlabel="step", ylabel="training loss", yscale="log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    write_file(out, lambda tmp: fig.savefig(tmp, dpi=110, format=Path(out).suffix[1:]))
    plt.close(fig)
    return out
