"""Navigation metrics: Success, SPL, SoftSPL, distance to goal, path length, collisions.

Definitions follow the papers the numbers are compared against:

* SPL (Anderson et al. 2018; AN-Eq. 15): ``S * l / max(p, l)`` with ``S`` the binary
  success, ``l`` the shortest-path (geodesic) length from start to goal and ``p`` the length of the path
  the agent walked.
* SoftSPL (Habitat-Lab ``SoftSPL``): ``(1 - d_T / d_0) * l / max(p, l)``, with the soft-success term
  clipped at 0, where ``d_T`` is the final geodesic distance to the goal and ``d_0 = l``. It rewards
  progress even when the episode fails.

Against habitat-lab 0.3.x's own measures (``habitat/tasks/nav/nav.py``: ``Success``, ``SPL``, ``SoftSPL``)
SPL and SoftSPL agree to 1e-16 on replayed trajectories. The edge cases, decided here:

* **Success with STOP** (``use_stop=True``, ImageNav's default): Habitat's definition exactly, 1 iff STOP is
  called with the geodesic distance to the goal ``d_T < r`` (strict), else 0; reaching the goal and
  never calling STOP is a failure.
* **Success without STOP** (``use_stop=False``, the paper's PointNav setting) has no Habitat counterpart:
  the episode ends in success on the first step with ``d < r``. It equals Habitat's Success for an agent
  whose STOP an oracle calls on that step, so these numbers are higher than (and must not be compared
  with) Habitat PointNav numbers, which need the agent's own STOP.
* **d_0 = 0** (start on the goal): Habitat divides by ``d_0`` and raises in SoftSPL (SPL gives 0 for any
  movement and 0/0 without). Here both SPL and SoftSPL are the episode's success (1 or 0): with nothing
  to walk every successful path is optimal, and there is no progress to give soft credit for. Episode
  files refuse a start on the goal (:data:`autonav.episodes.MIN_START_GOAL_DISTANCE`), so this only
  concerns episodes built in code.

:class:`MetricTracker` keeps the running values during an episode (the environments put them in
``info``); :func:`aggregate` turns per-episode records into means with 95% confidence intervals: Wilson's
score interval for the proportion ``success`` (always inside [0, 1]), Student's t for the others.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Metrics that are proportions of episodes: :func:`aggregate` gives them Wilson's interval.
PROPORTION_METRICS: frozenset[str] = frozenset({"success"})
#: Metrics that :func:`aggregate` summarises (in this order).
AGGREGATED_METRICS: tuple[str, ...] = (
    "success",
    "spl",
    "soft_spl",
    "distance_to_goal",
    "path_length",
    "collisions",
    "steps",
    "geodesic_distance",
)


def spl(success: bool, shortest_path: float, path_length: float) -> float:
    """Success weighted by path length, ``S * l / max(p, l)`` (0 for a failed episode)."""
    if not success:
        return 0.0
    if shortest_path <= 0.0:  # start already at the goal: any successful path is optimal
        return 1.0
    return float(shortest_path / max(path_length, shortest_path))


def soft_spl(final_distance: float, start_distance: float, path_length: float, *, success: bool = False) -> float:
    """Habitat's SoftSPL, ``max(0, 1 - d_T / d_0) * d_0 / max(p, d_0)``; credit for partial progress.

    At ``d_0 = 0``, where Habitat's formula divides by zero, it is ``success`` (1.0 or 0.0), as SPL is.
    """
    if start_distance <= 0.0:
        return float(bool(success))
    soft_success = max(0.0, 1.0 - final_distance / start_distance)
    return float(soft_success * start_distance / max(path_length, start_distance))


@dataclass
class EpisodeMetrics:
    """The record of one finished (or running) episode; ``dataclasses.asdict`` gives the JSON row."""

    episode_id: str
    scene_id: str
    success: bool
    spl: float
    soft_spl: float
    distance_to_goal: float
    """Final geodesic distance to the goal, metres."""
    path_length: float
    """Distance the agent actually walked, metres."""
    geodesic_distance: float
    """Shortest-path length from the start to the goal, metres (``l`` and ``d_0`` above)."""
    collisions: int
    steps: int
    difficulty: str = ""
    """Difficulty band of the episode (``easy`` / ``medium`` / ``hard``), for per-band tables."""
    extra: dict[str, float] = dataclasses.field(default_factory=dict)
    """Scalars a policy reports about its episode (e.g. the memory agent's node count), merged into the row."""

    def as_dict(self) -> dict[str, Any]:
        """Plain-data view (JSON rows, ``info`` dictionaries); shallow, as every field is a scalar
        (``dataclasses.asdict`` deep-copies and cost ~8% of an environment step)."""
        return {**{name: getattr(self, name) for name in _FIELD_NAMES}, **self.extra}


_FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(EpisodeMetrics) if f.name != "extra")


def metrics_from_info(info: Mapping[str, Any]) -> EpisodeMetrics:
    """The :class:`EpisodeMetrics` an env's step ``info`` carries (every env puts its tracker's result there)."""
    missing = [name for name in _FIELD_NAMES if name not in info]
    if missing:
        raise KeyError(f"info has no episode metrics ({missing[0]!r} missing)")
    return EpisodeMetrics(**{name: info[name] for name in _FIELD_NAMES})


class MetricTracker:
    """Running episode metrics, updated once per environment step.

    The environment owns the geometry (positions and geodesic distances); the tracker only accumulates,
    so it can be tested on hand-made trajectories without a simulator.
    """

    def __init__(self) -> None:
        self.reset("", "", (0.0, 0.0), 0.0)

    def reset(
        self, episode_id: str, scene_id: str, start_xy: Sequence[float], start_distance: float, difficulty: str = ""
    ) -> None:
        """Start a new episode at ``start_xy``, ``start_distance`` metres (geodesic) from the goal."""
        self.episode_id = episode_id
        self.scene_id = scene_id
        self.difficulty = difficulty
        self.start_distance = float(start_distance)
        self.distance = float(start_distance)
        self.path_length = 0.0
        self.collisions = 0
        self.steps = 0
        self.success = False
        self._last_xy = (float(start_xy[0]), float(start_xy[1]))

    def step(self, xy: Sequence[float], distance: float, collided: bool) -> None:
        """Record one action: the new position, its geodesic distance to the goal, the collision flag."""
        x, y = float(xy[0]), float(xy[1])
        self.path_length += math.hypot(x - self._last_xy[0], y - self._last_xy[1])
        self._last_xy = (x, y)
        self.distance = float(distance)
        self.collisions += int(bool(collided))
        self.steps += 1

    def mark_success(self, success: bool) -> None:
        """Set the success flag (the task decides: within the radius, with or without STOP)."""
        self.success = bool(success)

    def result(self) -> EpisodeMetrics:
        """The metrics as they stand now (final once the episode has ended)."""
        return EpisodeMetrics(
            episode_id=self.episode_id,
            scene_id=self.scene_id,
            success=self.success,
            spl=spl(self.success, self.start_distance, self.path_length),
            soft_spl=soft_spl(self.distance, self.start_distance, self.path_length, success=self.success),
            distance_to_goal=self.distance,
            path_length=self.path_length,
            geodesic_distance=self.start_distance,
            collisions=self.collisions,
            steps=self.steps,
            difficulty=self.difficulty,
        )


def mean_ci95(values: Iterable[float]) -> dict[str, float]:
    """Mean with a two-sided 95% Student-t confidence interval (``ci95`` is the half-width).

    The t quantile instead of 1.96 keeps the interval honest for the small evaluation sets used
    during search; with fewer than two values the interval is undefined and reported as NaN.
    """
    arr = np.asarray(list(values), dtype=np.float64)
    n = int(arr.size)
    if n == 0:
        return {"mean": math.nan, "ci95": math.nan, "low": math.nan, "high": math.nan, "std": math.nan, "n": 0}
    mean = float(arr.mean())
    if n < 2:
        half, std = math.nan, math.nan
    else:
        from scipy import stats  # lazy: scipy.stats costs ~1 s to import, environments never need it

        std = float(arr.std(ddof=1))
        half = float(stats.t.ppf(0.975, n - 1) * std / math.sqrt(n))
    return {"mean": mean, "ci95": half, "low": mean - half, "high": mean + half, "std": std, "n": n}


def proportion_ci95(values: Iterable[float]) -> dict[str, float]:
    """Proportion of 0/1 ``values`` with Wilson's 95% score interval; the keys of :func:`mean_ci95`.

    The t interval of a proportion leaves [0, 1] for small or lopsided samples (-0.55 for 1 success in 3);
    Wilson's stays inside, is defined from n = 1, and is not degenerate at 0 or n successes. It is not
    symmetric about the mean: ``low`` and ``high`` are its ends and ``ci95`` half its width.
    """
    arr = np.asarray(list(values), dtype=np.float64)
    n = int(arr.size)
    if n == 0:
        return {"mean": math.nan, "ci95": math.nan, "low": math.nan, "high": math.nan, "std": math.nan, "n": 0}
    if not np.isin(arr, (0.0, 1.0)).all():
        raise ValueError("proportion_ci95: expected values of 0 or 1")
    from scipy.stats import binomtest  # scipy's Wilson interval; metrics stays importable without it until here

    p = float(arr.mean())
    interval = binomtest(int(arr.sum()), n).proportion_ci(confidence_level=0.95, method="wilson")
    low, high = max(0.0, float(interval.low)), min(1.0, float(interval.high))
    std = float(arr.std(ddof=1)) if n > 1 else math.nan
    return {"mean": p, "ci95": (high - low) / 2, "low": low, "high": high, "std": std, "n": n}


def aggregate(records: Sequence[EpisodeMetrics | Mapping[str, Any]]) -> dict[str, dict[str, float]]:
    """Summarise per-episode records: ``{metric: {"mean", "ci95", "low", "high", "std", "n"}}``.

    Accepts :class:`EpisodeMetrics` or their dict form (e.g. rows read back from JSON).
    """
    rows = [r.as_dict() if isinstance(r, EpisodeMetrics) else dict(r) for r in records]
    summary: dict[str, dict[str, float]] = {}
    for name in AGGREGATED_METRICS:
        values = [float(row[name]) for row in rows if name in row]
        if values or not rows:
            summary[name] = proportion_ci95(values) if name in PROPORTION_METRICS else mean_ci95(values)
    return summary


def aggregate_by(
    records: Sequence[EpisodeMetrics | Mapping[str, Any]], key: str = "difficulty"
) -> dict[str, dict[str, dict[str, float]]]:
    """:func:`aggregate` per value of ``key`` (e.g. per difficulty band, the paper's SPL-vs-distance view)."""
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for r in records:
        row = r.as_dict() if isinstance(r, EpisodeMetrics) else r
        groups.setdefault(str(row.get(key, "")), []).append(row)
    return {name: aggregate(rows) for name, rows in sorted(groups.items())}


def format_summary(summary: Mapping[str, Mapping[str, float]], names: Sequence[str] = ("success", "spl", "soft_spl")) -> str:
    """One line such as ``success 0.800 ± 0.120 | spl 0.650 ± 0.100`` for logs and the CLI."""
    parts = []
    for name in names:
        if name in summary:
            m = summary[name]
            ci = "" if math.isnan(m["ci95"]) else f" ± {m['ci95']:.3f}"
            parts.append(f"{name} {m['mean']:.3f}{ci}")
    n = next(iter(summary.values()))["n"] if summary else 0
    return " | ".join(parts) + f" (n={int(n)})"
