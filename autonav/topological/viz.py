"""The graph memory drawn on the top-down map, with both decoders' attention (supplement Figure 2).

Nodes are squares where their view was stored, edges purple lines, the localised node red. Around each
node, a blue ring's strength is F_dec1's attention (query: the current view) and a red star's is F_dec2's
(query: the goal picture). The map is for the reader only; the agent never sees positions.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from autonav.sim.simulator import Simulator
from autonav.sim.splits import parse_scene_id
from autonav.topological.evaluate import GraphEpisode
from autonav.viz import MapCanvas, save_png

EDGE = (150, 60, 190)
NODE = (60, 60, 60)
LOCALISED = (220, 30, 30)
ATTEND_CURRENT = (30, 90, 230)
ATTEND_GOAL = (230, 40, 40)


def draw_graph(canvas: MapCanvas, record: GraphEpisode, step: int = -1, goal_radius: float = 1.0) -> np.ndarray:
    """The map of ``record`` with its memory at ``step`` (default: the last) and that step's attention."""
    episode = record.episode
    at = record.steps[step]
    walked = record.trajectory[: (step % len(record.steps)) + 2] if record.trajectory else []
    image = canvas.draw(walked, episode.start_xy, episode.goal_xy, goal_radius)
    side = max(3, int(round(0.10 * canvas.px_per_m)))
    slots = [i for i in np.flatnonzero(at.valid) if int(i) in record.node_xy]
    for i in slots:
        for j in np.flatnonzero(at.adjacency[i]):
            if j > i and int(j) in record.node_xy:
                cv2.line(image, canvas.to_px(record.node_xy[int(i)]), canvas.to_px(record.node_xy[int(j)]), EDGE, 2,
                         cv2.LINE_AA)
    top_current = float(at.attention_current.max()) or 1.0
    top_goal = float(at.attention_goal.max()) or 1.0
    for i in slots:
        u, v = canvas.to_px(record.node_xy[int(i)])
        strength = float(at.attention_current[i]) / top_current
        if strength > 0.05:
            ring = _mix(ATTEND_CURRENT, strength)
            cv2.circle(image, (u, v), side + 4, ring, 2 + int(3 * strength), cv2.LINE_AA)
        colour = LOCALISED if int(i) == at.current else NODE
        cv2.rectangle(image, (u - side // 2, v - side // 2), (u + side // 2, v + side // 2), colour, -1)
        goal_strength = float(at.attention_goal[i]) / top_goal
        if goal_strength > 0.05:
            cv2.drawMarker(image, (u + side, v - side), _mix(ATTEND_GOAL, goal_strength), cv2.MARKER_STAR,
                           8 + int(8 * goal_strength), 2, cv2.LINE_AA)
    return image


def _mix(colour: tuple[int, int, int], strength: float) -> tuple[int, int, int]:
    """``colour`` faded towards white as ``strength`` goes to 0 ("more vivid, more attention")."""
    s = float(np.clip(strength, 0.0, 1.0))
    return tuple(int(round(255 - s * (255 - c))) for c in colour)  # type: ignore[return-value]


def save_graph_pictures(records: list[GraphEpisode], out_dir: str | Path, sim_config: object,
                        goal_radius: float = 1.0) -> list[Path]:
    """One PNG per recorded episode (memory and attention at the last step), named by episode id."""
    out_dir = Path(out_dir)
    paths = []
    for record in records:
        if not record.steps:
            continue
        sim = Simulator(parse_scene_id(record.episode.scene_id), sim_config)  # type: ignore[arg-type]
        try:
            canvas = MapCanvas(sim.grid, sim.scene)
            image = draw_graph(canvas, record, -1, goal_radius)
        finally:
            sim.close()
        status = "success" if record.metrics.get("success") else "failure"
        nodes = int(record.steps[-1].valid.sum())
        paths.append(save_png(out_dir / f"graph_{record.episode.episode_id}_{status}_{nodes}nodes.png", image))
    return paths


__all__ = ["draw_graph", "save_graph_pictures"]
