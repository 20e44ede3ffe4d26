"""An env wrapper that plays the episodes it is handed, then idles: fixed episode lists on a vector env.

A vector env resets a finished env by itself (SB3's same-step autoreset), with no way to say which
episode comes next. Evaluation and DAgger collection need exactly that: a fixed list of episodes, each
played once, spread over the envs as they free up. :class:`EpisodeQueueEnv` holds one *pending*
episode, handed over by the learner with ``env_method("assign", episode, indices=[i])`` while the
current episode still runs; the autoreset then starts it. With nothing pending the env goes *idle*: it
keeps returning its last observation with zero reward and never ends, at no rendering cost, so the
other envs can finish the list. Idle steps carry ``info["idle"] = True``.

The terminal ``info`` of every episode also carries the trajectory (``info["trajectory"]``, the
poses the env recorded), because the autoreset clears the env's own copy before the learner sees it.
An optional ``labeller`` adds per-state extras to every ``info`` (DAgger's expert labels, computed where
the simulator lives).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym

from autonav.envs.base import NavEnv
from autonav.episodes import Episode

Labeller = Callable[[NavEnv], dict[str, Any]]
"""``labeller(env) -> dict``: extras about the env's current state, merged into the reset / step info."""


class EpisodeQueueEnv(gym.Wrapper):
    """Plays assigned episodes one after the other; idles when none is pending (module doc)."""

    def __init__(self, env: NavEnv, labeller: Labeller | None = None) -> None:
        super().__init__(env)
        self._pending: Episode | None = None
        self._idle = True
        self._last: tuple[Any, dict[str, Any]] | None = None
        self._labeller = labeller

    @property
    def idle(self) -> bool:
        """True when the last reset found no episode to play."""
        return self._idle

    def assign(self, episode: Episode | None) -> None:
        """The episode the next reset starts (None: go idle at the next reset)."""
        if episode is not None and not isinstance(episode, Episode):
            raise TypeError(f"assign: expected an autonav Episode or None, got {type(episode).__name__}")
        self._pending = episode

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if options and "episode" in options:
            self._pending = options["episode"]
        if self._pending is None:
            if self._last is None:
                raise RuntimeError("EpisodeQueueEnv: reset with no episode assigned and none played before")
            self._idle = True
            return self._last[0], {"idle": True}
        episode, self._pending = self._pending, None
        obs, info = self.env.reset(seed=seed, options={"episode": episode})
        self._idle = False
        info = self._label(info)
        self._last = (obs, info)
        return obs, info

    def step(self, action: int) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self._idle:
            assert self._last is not None
            return self._last[0], 0.0, False, False, {"idle": True}
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            info["trajectory"] = list(self.env.unwrapped.trajectory)
        else:
            info = self._label(info)
        self._last = (obs, info)
        return obs, reward, terminated, truncated, info

    def _label(self, info: dict[str, Any]) -> dict[str, Any]:
        if self._labeller is not None:
            info.update(self._labeller(self.env.unwrapped))
        return info


__all__ = ["EpisodeQueueEnv", "Labeller"]
