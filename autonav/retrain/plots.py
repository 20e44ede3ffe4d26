"""Pictures of an evaluation: SPL against the start's geodesic distance (seed Figure 4, bottom) and
top-down trajectories of a few episodes (drawn with :mod:`autonav.viz`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from autonav.episodes import Episode, scene_grid
from autonav.metrics import EpisodeMetrics, mean_ci95
from autonav.sim.scene import generate_scene
from autonav.sim.simulator import SimConfig
from autonav.sim.splits import parse_scene_id
from autonav.viz import MapCanvas, save_png

DISTANCE_BIN_M = 1.0
"""Width of the geodesic-distance bins of the SPL curve, metres."""


def _rows(records: Sequence[EpisodeMetrics | Mapping[str, Any]]) -> list[dict[str, Any]]:
    return [r.as_dict() if isinstance(r, EpisodeMetrics) else dict(r) for r in records]


def spl_by_distance(records: Sequence[EpisodeMetrics | Mapping[str, Any]], bin_width: float = DISTANCE_BIN_M
                    ) -> list[dict[str, float]]:
    """Mean SPL (95% CI: ``mean``, ``ci95``, ``low``, ``high``, ``n``) per geodesic-distance bin ``[bin_low,
    bin_high)`` of width ``bin_width``; bins without episodes are left out."""
    groups: dict[int, list[float]] = {}
    for row in _rows(records):
        groups.setdefault(int(float(row["geodesic_distance"]) // bin_width), []).append(float(row["spl"]))
    out = []
    for k in sorted(groups):
        stats = mean_ci95(groups[k])
        out.append({**stats, "bin_low": k * bin_width, "bin_high": (k + 1) * bin_width, "centre": (k + 0.5) * bin_width})
    return out


def plot_spl_vs_distance(curves: Mapping[str, Sequence[EpisodeMetrics | Mapping[str, Any]]], path: str | Path,
                         bin_width: float = DISTANCE_BIN_M, title: str = "SPL vs. starting geodesic distance") -> Path:
    """One line per agent: mean SPL with 95% CI bars per distance bin (PNG, matplotlib Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    for label, records in curves.items():
        bins = spl_by_distance(records, bin_width)
        if not bins:
            continue
        x = [b["centre"] for b in bins]
        y = [b["mean"] for b in bins]
        err = [0.0 if np.isnan(b["ci95"]) else b["ci95"] for b in bins]
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=f"{label}")
    ax.set_xlabel("geodesic distance start → goal (m)")
    ax.set_ylabel("mean SPL (95% CI)")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    if curves:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def save_trajectory_maps(
    episodes: Sequence[Episode], records: Sequence[EpisodeMetrics], trajectories: Mapping[str, Sequence[Sequence[float]]],
    sim: SimConfig, out_dir: str | Path, count: int, goal_radius: float,
) -> list[Path]:
    """Top-down maps of the first ``count`` episodes with the path walked, captioned with the outcome."""
    out = Path(out_dir)
    written: list[Path] = []
    canvases: dict[str, MapCanvas] = {}
    for episode, record in list(zip(episodes, records))[:count]:
        if episode.episode_id not in trajectories:
            continue
        if episode.scene_id not in canvases:
            seed = parse_scene_id(episode.scene_id)
            canvases[episode.scene_id] = MapCanvas(scene_grid(seed, sim), generate_scene(seed), size=360)
        image = canvases[episode.scene_id].draw(trajectories[episode.episode_id], episode.start_xy, episode.goal_xy,
                                                goal_radius)
        caption = (f"ep {episode.episode_id} {episode.info.get('difficulty', '')} {record.geodesic_distance:.1f} m: "
                   f"{'success' if record.success else 'fail'} spl {record.spl:.2f} steps {record.steps}")
        banner = np.full((22, image.shape[1], 3), 255, dtype=np.uint8)
        cv2.putText(banner, caption, (6, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        image = np.concatenate([banner, image], axis=0)
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in episode.episode_id)
        name = f"episode_{safe}_{'success' if record.success else 'fail'}.png"
        written.append(save_png(out / name, image))
    return written


__all__ = ["DISTANCE_BIN_M", "plot_spl_vs_distance", "save_trajectory_maps", "spl_by_distance"]
