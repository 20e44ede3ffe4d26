"""The navigation episode loop shared by PointNav and ImageNav.

:class:`NavEnv` owns what both tasks have in common: choosing the next episode (from a list or sampled
from the split's scenes), stepping the simulator, the reward of AN-Eq. 1, the success and
termination rules with and without STOP, the visual sensors and the running metrics in ``info``.
A task subclass adds only its goal sensor (:meth:`_goal_space`, :meth:`_begin_episode`,
:meth:`_goal_observation`).

Autoreset: the environment itself never resets; gymnasium's vector envs reset on the next step and
SB3's in the same step, which is why the final ``info`` of every episode carries all its metrics.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from autonav.envs.config import NavTaskConfig
from autonav.envs.sim_cache import SimulatorCache
from autonav.episodes import Episode, load_episodes, sample_episode
from autonav.errors import EpisodeError
from autonav.metrics import EpisodeMetrics, MetricTracker
from autonav.sim.agent import Action, AgentState
from autonav.sim.normals import normals_from_depth
from autonav.sim.simulator import Simulator
from autonav.sim.splits import SPLITS, parse_scene_id, scene_id as make_scene_id, scene_seeds

Obs = dict[str, Any]


class NavEnv(gym.Env[Obs, int]):
    """Base class; use :class:`~autonav.envs.PointNavEnv` or :class:`~autonav.envs.ImageNavEnv`."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        config: NavTaskConfig,
        split: str = "train",
        episodes: str | Path | Sequence[Episode] | None = None,
        render_mode: str | None = None,
    ) -> None:
        if split not in SPLITS:
            raise EpisodeError(f"split: unknown split '{split}' (known: {', '.join(SPLITS)})")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.config = config
        self.split = split
        self.render_mode = render_mode
        if isinstance(episodes, (str, Path)):
            episodes = load_episodes(episodes, sim_config=config.sim)
        self.episodes: list[Episode] | None = list(episodes) if episodes is not None else None
        if self.episodes is not None and not self.episodes:
            raise EpisodeError("episodes: the episode list is empty")
        self.num_actions = 4 if config.use_stop else 3
        self.action_space = spaces.Discrete(self.num_actions)
        self.observation_space = spaces.Dict(self._observation_spaces())

        self._sims = SimulatorCache(config.sim, max_alive=config.max_simulators)
        self._tracker = MetricTracker()
        self._episode_cursor = 0
        self._scene_seeds = scene_seeds(split, config.num_scenes or len(SPLITS[split]))
        self._scene_seed: int | None = None
        self._scene_episodes_left = 0
        self._sampled_count = 0
        self.sim: Simulator | None = None
        self.current_episode: Episode | None = None
        self.trajectory: list[tuple[float, float, float]] = []
        """Agent poses ``(x, y, yaw)`` since the episode start (for maps and videos)."""
        self._distance = 0.0
        self._prev_action = self.num_actions
        self._done = True
        self._last_rgb: np.ndarray | None = None
        self._canvas: tuple[str, Any] | None = None

    # ---------------------------------------------------------------------------------------------------
    # Spaces

    def _observation_spaces(self) -> dict[str, spaces.Space]:
        h, w = self._view_shape()
        sensors = self.config.sensors
        out: dict[str, spaces.Space] = {}
        if sensors.rgb:
            out["rgb"] = spaces.Box(0, 255, (h, w, 3), np.uint8)
        if sensors.depth:
            out["depth"] = spaces.Box(0.0, 1.0, (h, w, 1), np.float32)
        if sensors.normals:
            out["normals"] = spaces.Box(-1.0, 1.0, (h, w, 3), np.float32)
        if sensors.prev_action:
            out["prev_action"] = spaces.Discrete(self.num_actions + 1)
        out.update(self._goal_space())
        return out

    def _view_shape(self) -> tuple[int, int]:
        """Height and width of one visual observation."""
        return self.config.sim.height, self.config.sim.width

    def _goal_space(self) -> dict[str, spaces.Space]:
        raise NotImplementedError

    # ---------------------------------------------------------------------------------------------------
    # Task hooks

    def _begin_episode(self, sim: Simulator, episode: Episode) -> None:
        """Called after the agent is placed at the start (ImageNav renders its goal picture here)."""

    def _goal_observation(self) -> dict[str, Any]:
        raise NotImplementedError

    def _render_views(self) -> tuple[np.ndarray, np.ndarray]:
        """``(rgb uint8 HxWx3, depth float32 HxW metres)`` from the agent's current pose."""
        assert self.sim is not None
        frame = self.sim.render()
        return frame.rgb, frame.depth

    def _normals(self, depth: np.ndarray) -> np.ndarray:
        return normals_from_depth(depth, self.config.sim.hfov)

    # ---------------------------------------------------------------------------------------------------
    # Episode selection

    def _next_episode(self, options: dict[str, Any]) -> Episode:
        if "episode" in options:
            episode = options["episode"]
            if not isinstance(episode, Episode):
                raise TypeError("options['episode'] must be an autonav.episodes.Episode")
            return episode
        if self.episodes is None:
            if "episode_index" in options or "episode_id" in options:
                raise ValueError("options episode_index / episode_id need an environment built with episodes")
            return self._sample_episode()
        if "episode_id" in options:
            wanted = str(options["episode_id"])
            for ep in self.episodes:
                if ep.episode_id == wanted:
                    return ep
            raise EpisodeError(f"episode {wanted}: not in this environment's episode list")
        if "episode_index" in options:
            return self.episodes[int(options["episode_index"]) % len(self.episodes)]
        if self.config.shuffle_episodes:
            return self.episodes[int(self.np_random.integers(len(self.episodes)))]
        episode = self.episodes[self._episode_cursor % len(self.episodes)]
        self._episode_cursor += 1
        return episode

    def _sample_episode(self) -> Episode:
        """Draw a fresh episode; stays in one scene for ``episodes_per_scene`` episodes, then moves on."""
        rng = self.np_random
        for _ in range(8):
            if self._scene_seed is None or self._scene_episodes_left <= 0:
                self._scene_seed = int(self._scene_seeds[int(rng.integers(len(self._scene_seeds)))])
                self._scene_episodes_left = self.config.episodes_per_scene
            sim = self._sims.get(self._scene_seed)
            band = self.config.bands[int(rng.integers(len(self.config.bands)))]
            episode = sample_episode(
                sim.grid, sim.distance_field, rng, band,
                episode_id=f"{self.split}-{self._sampled_count}", scene_id=make_scene_id(self._scene_seed),
            )
            if episode is not None:
                self._scene_episodes_left -= 1
                self._sampled_count += 1
                return episode
            self._scene_episodes_left = 0  # this scene cannot host the band; try another scene
        raise EpisodeError(f"split {self.split}: could not sample an episode in bands {self.config.bands}")

    # ---------------------------------------------------------------------------------------------------
    # gymnasium API

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Obs, dict[str, Any]]:
        """Start the next episode. ``options`` may name one: ``episode`` (an Episode), ``episode_index``
        or ``episode_id`` (in the environment's list)."""
        super().reset(seed=seed)
        if seed is not None:  # seeding restarts the episode stream, so equal seeds give equal episodes
            self._episode_cursor = self._sampled_count = self._scene_episodes_left = 0
            self._scene_seed = None
        episode = self._next_episode(options or {})
        sim = self._sims.get(parse_scene_id(episode.scene_id))
        sx, sy = episode.start_xy
        try:
            sim.set_state(AgentState(sx, sy, episode.start_yaw))
        except (ValueError, EpisodeError):
            raise EpisodeError(
                f"episode {episode.episode_id}: start position ({sx:.2f}, {sy:.2f}) is inside an obstacle "
                f"of {episode.scene_id}"
            ) from None
        distance = sim.geodesic_distance(episode.start_xy, episode.goal_xy)
        if not math.isfinite(distance):
            raise EpisodeError(f"episode {episode.episode_id}: goal is unreachable from the start in {episode.scene_id}")
        self.sim = sim
        self.current_episode = episode
        self._distance = float(distance)
        self._prev_action = self.num_actions
        self._done = False
        self.trajectory = [(sx, sy, episode.start_yaw)]
        self._tracker.reset(
            episode.episode_id, episode.scene_id, episode.start_xy, self._distance,
            difficulty=str(episode.info.get("difficulty", "")),
        )
        self._begin_episode(sim, episode)
        return self._observe(), self._info()

    def step(self, action: int) -> tuple[Obs, float, bool, bool, dict[str, Any]]:
        if self._done or self.sim is None:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        action = int(action)
        if not 0 <= action < self.num_actions:
            raise ValueError(f"action {action} outside Discrete({self.num_actions})")
        sim, cfg = self.sim, self.config
        previous = self._distance
        terminated = success = False
        if cfg.use_stop and action == Action.STOP:
            terminated = True
            success = self._distance < cfg.success_distance
            self._tracker.step(self._xy(), self._distance, collided=False)
        else:
            collided = bool(sim.step(action))
            d = sim.geodesic_distance(self._xy(), self._goal_xy())
            # A cell on the grid's boundary can read as unreachable; keep the last known distance then.
            self._distance = float(d) if math.isfinite(d) else previous
            self._tracker.step(self._xy(), self._distance, collided)
            if not cfg.use_stop and self._distance < cfg.success_distance:
                terminated = success = True
        state = sim.state
        self.trajectory.append((float(state.x), float(state.y), float(state.yaw)))
        truncated = not terminated and self._tracker.steps >= cfg.max_steps
        self._tracker.mark_success(success)
        reward = cfg.reward.progress_scale * (previous - self._distance) + cfg.reward.slack + (cfg.reward.success_bonus if success else 0.0)
        self._prev_action = action
        self._done = terminated or truncated
        return self._observe(), float(reward), bool(terminated), bool(truncated), self._info()

    def render(self) -> np.ndarray | None:
        """``rgb_array``: the last RGB view beside the top-down map with the trajectory so far."""
        if self.render_mode != "rgb_array" or self.sim is None or self.current_episode is None:
            return None
        from autonav.viz import MapCanvas, side_by_side

        assert self._last_rgb is not None
        scene_key = self.current_episode.scene_id
        if self._canvas is None or self._canvas[0] != scene_key:  # the static map is drawn once per scene
            self._canvas = (scene_key, MapCanvas(self.sim.grid, self.sim.scene))
        ep = self.current_episode
        m = self._canvas[1].draw(self.trajectory, ep.start_xy, ep.goal_xy, self.config.success_distance)
        return side_by_side(self._last_rgb, m)

    def close(self) -> None:
        self._sims.close()
        self.sim = None
        super().close()

    # ---------------------------------------------------------------------------------------------------
    # Helpers

    def _xy(self) -> tuple[float, float]:
        assert self.sim is not None
        return float(self.sim.state.x), float(self.sim.state.y)

    def _goal_xy(self) -> tuple[float, float]:
        assert self.current_episode is not None
        return self.current_episode.goal_xy

    def _observe(self) -> Obs:
        sensors = self.config.sensors
        rgb, depth = self._render_views()
        self._last_rgb = rgb
        obs: Obs = {}
        if sensors.rgb:
            obs["rgb"] = np.ascontiguousarray(rgb, dtype=np.uint8)
        if sensors.depth:
            obs["depth"] = np.clip(depth / self.config.sim.far, 0.0, 1.0).astype(np.float32)[..., None]
        if sensors.normals:
            obs["normals"] = np.clip(self._normals(depth), -1.0, 1.0).astype(np.float32)
        if sensors.prev_action:
            obs["prev_action"] = np.int64(self._prev_action)
        obs.update(self._goal_observation())
        return obs

    def _info(self) -> dict[str, Any]:
        return self._tracker.result().as_dict()

    @property
    def metrics(self) -> EpisodeMetrics:
        """The current episode's :class:`~autonav.metrics.EpisodeMetrics`."""
        return self._tracker.result()

    @property
    def done(self) -> bool:
        """True once the current episode has terminated or been truncated."""
        return self._done


def polar_goal(agent_xy: Sequence[float], agent_yaw: float, goal_xy: Sequence[float]) -> np.ndarray:
    """Habitat's ``pointgoal_with_gps_compass`` in polar form: ``[distance, angle]`` (float32).

    ``distance`` is Euclidean (metres); ``angle`` is the goal's bearing relative to the agent heading,
    counter-clockwise positive (goal to the left is positive), wrapped to ``[-pi, pi)``.
    """
    dx, dy = goal_xy[0] - agent_xy[0], goal_xy[1] - agent_xy[1]
    angle = (math.atan2(dy, dx) - agent_yaw + math.pi) % (2.0 * math.pi) - math.pi
    return np.array([math.hypot(dx, dy), angle], dtype=np.float32)
