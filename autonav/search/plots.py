"""The figure that shows how the search decided: softmax(β) of every layer over the iterations."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: files only
import matplotlib.pyplot as plt  # noqa: E402


def plot_beta_history(history: Sequence[dict[str, Any]], candidates: Sequence[Sequence[str]], path: str | Path) -> Path:
    """One panel per searchable layer, one line per candidate op; returns the PNG path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    layers = len(candidates)
    cols = min(4, layers)
    rows = -(-layers // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.8 * rows), squeeze=False, sharey=True)
    steps = [h["iteration"] for h in history]
    for layer, names in enumerate(candidates):
        ax = axes[layer // cols][layer % cols]
        for op, name in enumerate(names):
            ax.plot(steps, [h["probs"][layer][op] for h in history], label=name, linewidth=1.4)
        ax.set_title(f"layer {layer}", fontsize=9)
        ax.set_xlabel("policy updates", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if layer % cols == 0:
            ax.set_ylabel("softmax(β)", fontsize=8)
        ax.legend(fontsize=6, loc="upper left")
    for extra in range(layers, rows * cols):
        axes[extra // cols][extra % cols].axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
