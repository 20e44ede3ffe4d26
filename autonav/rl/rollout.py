"""Rollout storage and collection from an SB3 vector env, for recurrent PPO with a frozen encoder.

**Features, not frames.** The encoder is frozen in Stage 3, so its feature ``f(o_t)`` is computed once per
step here and stored (``[T, N, D]``); the PPO update replays only the policy (GRU and heads) and never
re-runs the CNN, and the buffer is ``D`` floats per step instead of a whole RGB-D frame.

**Autoreset.** SB3's ``VecEnv.step`` resets a finished env *in the same step* (unlike gymnasium 1.x's
vector envs, which reset on the next one): the returned observation is already the new episode's first,
the last one of the old episode is ``infos[i]["terminal_observation"]``, and ``TimeLimit.truncated`` is
set when the episode was cut off by its step limit (SB3 sets it from the env's ``truncated`` flag -
``truncated and not terminated`` - so our envs' own step limit counts, no TimeLimit wrapper needed).

**Hidden state.** ``masks[t, n] == 0`` marks the first step of an episode (:mod:`autonav.policy.recurrent`).
After each step the carried state of every env that just finished is set to zero, so the state entering
an episode's first step is exactly zero (the policy also multiplies by the mask; both agree). The rollout
keeps ``hidden0``, the state before its first step, which is all the update needs to replay any subset
of envs from the start (STYLE item 2).

**Encoding once per observation.** Each observation is encoded exactly once, when it arrives
(:meth:`Agent.encode_step`, which also sees the masks), and the result is kept until it is acted on - by
the next step or by the next :meth:`RolloutCollector.collect`. An agent with a stateful perception module
(the topological memory of :mod:`autonav.topological`, which must add each view to its graph once) relies
on this; terminal observations of truncated episodes go through :meth:`Agent.encode_terminal`, which
must not change that state.

**Truncation.** For an env truncated at step ``t`` the value of its terminal observation is computed with
the hidden state *after* step ``t`` (the episode's history, not a reset state), ``prev_action = a_t`` and
``mask = 1``, and stored in ``bootstrap[t]``; :func:`autonav.rl.gae.compute_gae` adds ``gamma`` times it
to ``r_t``.

**Preemption (DD-PPO, Wijmans et al. 2020, Sec. 4).** Under torchrun one slow rank would hold every other
rank at the gradient all-reduce. :meth:`RolloutCollector.collect` takes a ``stop`` test, asked before each
step after the first, and ends the rollout there: it is then ``T' < num_steps`` steps long and ends as any
rollout does (``last_value`` is the value of the state it stopped in, the episodes go on in the next
rollout), so GAE bootstraps from that state and ``hidden0`` / the masks keep their meaning.
:class:`RolloutPreemption` is that test: every rank adds 1 to a per-rollout counter in a
``torch.distributed`` store when its rollout is done, and a rank still collecting stops once the counter
reaches ``threshold * world_size`` (after a minimum share of its steps).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from datetime import timedelta
from typing import Any, NamedTuple

import numpy as np
import torch
from stable_baselines3.common.vec_env import VecEnv
import torch.distributed as dist
from torch import Tensor

from autonav.policy import NO_ACTION, Agent
from autonav.utils.distributed import TIMEOUT_ENV, broadcast_object, context

Observations = Mapping[str, np.ndarray]


@dataclass(frozen=True)
class Rollout:
    """``T`` steps of ``N`` envs, time-major; row ``t`` is what the policy saw and did at step ``t``.

    ``T`` is the collector's ``num_steps``, or fewer where DD-PPO's preemption stopped the rollout early."""

    features: Tensor  # [T, N, D] frozen-encoder features
    goals: Tensor  # [T, N, G] goal vectors (agent.goal_fn)
    prev_actions: Tensor  # [T, N] long, the previous action fed to the GRU (NO_ACTION at the very start)
    masks: Tensor  # [T, N] float, 0 = first step of an episode
    actions: Tensor  # [T, N] long, sampled action
    log_probs: Tensor  # [T, N] log pi(a_t | history) at collection time
    values: Tensor  # [T, N] V(history) at collection time
    rewards: Tensor  # [T, N] env rewards as returned (no bootstrap added)
    bootstrap: Tensor  # [T, N] V(terminal observation) where step t was truncated, else 0
    hidden0: Tensor  # [1, N, H] GRU state before step 0
    last_value: Tensor  # [N] V of the step after the rollout
    last_mask: Tensor  # [N] mask of the step after the rollout

    @property
    def num_steps(self) -> int:
        return int(self.actions.shape[0])

    @property
    def num_envs(self) -> int:
        return int(self.actions.shape[1])

    def select_envs(self, env_index: Tensor | np.ndarray | Sequence[int]) -> Rollout:
        """The same rollout restricted to some envs (whole sequences, in time order, with their start state)."""
        idx = torch.as_tensor(np.asarray(env_index), dtype=torch.long, device=self.actions.device)
        picked: dict[str, Tensor] = {}
        for f in fields(self):
            value: Tensor = getattr(self, f.name)
            picked[f.name] = value[idx] if f.name in ("last_value", "last_mask") else value[:, idx]
        return Rollout(**picked)


class EpisodeRecord(NamedTuple):
    """One episode that finished during a rollout; ``success`` / ``spl`` are None if the env's info lacks them."""

    episode_return: float
    length: int
    success: float | None
    spl: float | None
    truncated: bool


class RolloutCollector:
    """Steps vector envs with an :class:`Agent` and fills :class:`Rollout` s, carrying state between them.

    The collector owns the envs' current observations, the GRU state, the previous actions and the masks,
    so consecutive :meth:`collect` calls continue the same episodes (as PPO requires). Call :meth:`reset`
    once before the first :meth:`collect`.

    **Env groups (pipelining).** ``env`` may be a sequence of vector envs, the *groups*; env ``i`` of the
    rollout is then the ``i``-th env of their concatenation. Each step acts on one group and sends its
    actions (``step_async``) before waiting for the next group's observations, so the learner's encoder
    forward for one group runs while the other group's workers render. On 2 cores this is what lifts a
    rollout from the sum of render and forward time towards the larger of the two (issue 12). With one
    group the order of operations, and so every random draw, is that of a plain step loop. The groups'
    envs are seeded as one vector env of their concatenation would be (env ``i`` gets ``seed + i``).
    """

    def __init__(
        self,
        agent: Agent,
        env: VecEnv | Sequence[VecEnv],
        num_steps: int,
        generator: torch.Generator | None = None,
    ) -> None:
        if num_steps < 1:
            raise ValueError(f"num_steps: expected >= 1, got {num_steps}")
        self.agent = agent
        self.groups: list[VecEnv] = [env] if isinstance(env, VecEnv) else list(env)
        if not self.groups:
            raise ValueError("RolloutCollector: no vector env given")
        if len(self.groups) > 1 and not getattr(agent, "pipelines", True):
            raise ValueError(f"{type(agent).__name__} keeps one perception state for all envs; "
                             f"it cannot act on {len(self.groups)} env groups")
        offsets = np.cumsum([0] + [g.num_envs for g in self.groups])
        self._slices = [slice(int(a), int(b)) for a, b in zip(offsets[:-1], offsets[1:])]
        self.env = self.groups[0] if len(self.groups) == 1 else None
        self.num_steps = num_steps
        self.num_envs = int(offsets[-1])
        self.generator = generator
        self.device = agent.policy.actor.weight.device
        self._encoded: list[tuple[Tensor, Tensor] | None] = [None] * len(self.groups)
        self.hidden = agent.policy.initial_hidden(self.num_envs, self.device)
        self.prev_action = torch.full((self.num_envs,), NO_ACTION, dtype=torch.long, device=self.device)
        self.masks = torch.zeros(self.num_envs, device=self.device)
        self._return = np.zeros(self.num_envs, dtype=np.float64)
        self._length = np.zeros(self.num_envs, dtype=np.int64)

    def reset(self, seed: int | None = None) -> None:
        """Reset every env (seeded if ``seed`` is given) and start from zero state: all envs begin an episode."""
        self.hidden = self.agent.policy.initial_hidden(self.num_envs, self.device)
        self.prev_action.fill_(NO_ACTION)
        self.masks.zero_()
        for g, (env, sl) in enumerate(zip(self.groups, self._slices)):
            if seed is not None:
                env.seed(seed + sl.start)
            obs = env.reset()
            if not isinstance(obs, Mapping):
                raise TypeError(f"RolloutCollector needs a Dict observation space, got {type(obs).__name__}")
            with torch.no_grad():
                self._encoded[g] = self._encode(obs, sl)
        self._return[:] = 0.0
        self._length[:] = 0

    def _encode(self, obs: Observations, sl: slice) -> tuple[Tensor, Tensor]:
        """``agent.encode_step`` for the envs ``sl`` (the whole batch when there is one group)."""
        return self.agent.encode_step(obs, self.masks[sl])

    @torch.no_grad()
    def collect(self, stop: Callable[[int], bool] | None = None) -> tuple[Rollout, list[EpisodeRecord]]:
        """Run ``num_steps`` steps in every env; return the rollout and the episodes that ended in it.

        ``stop(t)`` is asked before each step ``t >= 1`` (``t`` steps are done); True ends the rollout there,
        ``t`` steps long (DD-PPO's preemption, module docstring). None: always ``num_steps``.
        """
        if any(e is None for e in self._encoded):
            raise RuntimeError("RolloutCollector.collect: call reset() first")
        t_len, groups = self.num_steps, len(self.groups)
        policy = self.agent.policy
        hidden0 = self.hidden.clone()
        names = ("features", "goals", "prev_actions", "masks", "actions", "log_probs", "values", "rewards", "bootstrap")
        steps: dict[str, list[list[Tensor]]] = {name: [[] for _ in range(t_len)] for name in names}
        episodes: list[EpisodeRecord] = []
        pending: list[Any] = [None] * groups  # the act result whose step is in flight, per group

        def start(g: int, t: int) -> None:
            """Act on group ``g``'s current observation (step ``t``) and send its actions."""
            sl = self._slices[g]
            features, goals = self._encoded[g]  # type: ignore[misc]
            act = policy.act(features, goals, self.prev_action[sl], self.hidden[:, sl], self.masks[sl],
                             generator=self.generator)
            self.groups[g].step_async(act.action.cpu().numpy())
            for name, value in (("features", features), ("goals", goals),
                                ("prev_actions", self.prev_action[sl].clone()), ("masks", self.masks[sl].clone()),
                                ("actions", act.action), ("log_probs", act.log_prob), ("values", act.value)):
                steps[name][t].append(value.to(self.device))
            pending[g] = act

        def finish(g: int, t: int) -> None:
            """Receive group ``g``'s step ``t``; book rewards and episode ends; encode its next observation."""
            sl, act = self._slices[g], pending[g]
            next_obs, rewards, dones, infos = self.groups[g].step_wait()
            steps["rewards"][t].append(torch.as_tensor(rewards, dtype=torch.float32, device=self.device))
            steps["bootstrap"][t].append(self._truncation_values(act.action, act.hidden, dones, infos, sl.start))
            episodes.extend(self._track_episodes(rewards, dones, infos, sl))
            # Episodes that ended restart from zero state with no previous action.
            masks = torch.as_tensor(1.0 - dones.astype(np.float32), device=self.device)
            self.masks[sl] = masks
            self.hidden[:, sl] = act.hidden * masks.view(1, -1, 1)
            self.prev_action[sl] = torch.where(masks > 0, act.action, torch.full_like(act.action, NO_ACTION))
            self._encoded[g] = self._encode(next_obs, sl)

        done = t_len
        for t in range(t_len):
            if t > 0 and stop is not None and stop(t):
                done = t  # every group has step t - 1 in flight: finish it and end here
                break
            for g in range(groups):
                if t > 0:
                    finish(g, t - 1)
                start(g, t)
        for g in range(groups):
            finish(g, done - 1)

        features = torch.cat([e[0] for e in self._encoded])  # type: ignore[index]
        goals = torch.cat([e[1] for e in self._encoded])  # type: ignore[index]
        last = policy.forward_step(features, goals, self.prev_action, self.hidden, self.masks)
        rollout = Rollout(
            **{name: torch.stack([torch.cat(parts) for parts in per_step[:done]]) for name, per_step in steps.items()},
            hidden0=hidden0,
            last_value=last.value,
            last_mask=self.masks.clone(),
        )
        return rollout, episodes

    def _truncation_values(self, actions: Tensor, hidden: Tensor, dones: np.ndarray, infos: Sequence[dict],
                           offset: int = 0) -> Tensor:
        """``V(terminal observation)`` for envs of one group cut off by their time limit this step (0 elsewhere).

        ``actions`` / ``hidden`` / ``dones`` / ``infos`` are the group's; ``offset`` is its first env's index
        in the rollout (what ``encode_terminal`` is told).
        """
        out = torch.zeros(len(dones), device=self.device)
        cut = [i for i in range(len(dones)) if dones[i] and infos[i].get("TimeLimit.truncated", False)]
        if not cut:
            return out
        missing = [i for i in cut if "terminal_observation" not in infos[i]]
        if missing:
            raise KeyError(f"env {offset + missing[0]}: truncated but infos has no 'terminal_observation' "
                           "(not an SB3 VecEnv?)")
        terminal = _stack([infos[i]["terminal_observation"] for i in cut])
        idx = torch.as_tensor(cut, dtype=torch.long, device=self.device)
        features, goals = self.agent.encode_terminal(terminal, idx + offset)
        ones = torch.ones(len(cut), device=self.device)
        value = self.agent.policy.forward_step(features, goals, actions[idx], hidden[:, idx], ones).value
        out[idx] = value
        return out

    def _track_episodes(self, rewards: np.ndarray, dones: np.ndarray, infos: Sequence[dict],
                        sl: slice = slice(None)) -> list[EpisodeRecord]:
        """Accumulate returns and lengths of the envs ``sl``; a record for each whose episode ended this step."""
        returns, lengths = self._return[sl], self._length[sl]  # views: updated in place
        returns += rewards
        lengths += 1
        finished = []
        for i in np.flatnonzero(dones):
            info = infos[i]
            finished.append(
                EpisodeRecord(
                    episode_return=float(returns[i]),
                    length=int(lengths[i]),
                    success=_optional_float(info.get("success")),
                    spl=_optional_float(info.get("spl")),
                    truncated=bool(info.get("TimeLimit.truncated", False)),
                )
            )
            returns[i] = 0.0
            lengths[i] = 0
        return finished


class RolloutPreemption:
    """DD-PPO's preemption threshold for stragglers (Wijmans et al. 2020, Sec. 4), over a ``TCPStore``.

    Each rollout gets its own counter key (the ranks collect in lockstep, so the ``i``-th rollout of every
    rank uses key ``i``; no counter is ever reset, so no rank can miss one). A rank adds 1 when its rollout
    ends; a rank still collecting stops once the count is ``>= threshold * world_size`` and it has at least
    ``min_steps`` steps. Rank 0 serves the store on a free port (habitat-lab's DD-PPO serves its own beside
    torchrun's, at ``MASTER_PORT + 1``) and hands the port to the others, which connect to ``MASTER_ADDR``:
    no port is assumed free, but rank 0 must run on the ``MASTER_ADDR`` host (torchrun's static rendezvous).
    """

    def __init__(self, store: dist.Store, threshold: float, min_steps: int, world_size: int) -> None:
        self.store, self.min_steps = store, min_steps
        self.needed = threshold * world_size
        self._rollouts = 0

    @classmethod
    def connect(cls, threshold: float, min_fraction: float, num_steps: int) -> RolloutPreemption:
        """Open the store on every rank (a collective: every rank must call it)."""
        ctx = context()
        host = os.environ.get("MASTER_ADDR", "127.0.0.1")
        timeout = timedelta(seconds=float(os.environ.get(TIMEOUT_ENV, 6 * 3600)))
        server = dist.TCPStore(host, 0, None, True, timeout, wait_for_workers=False) if ctx.main else None
        port = broadcast_object(server.port if server is not None else 0)
        store = server if server is not None else dist.TCPStore(host, port, None, False, timeout)
        min_steps = max(1, math.ceil(min_fraction * num_steps))
        return cls(dist.PrefixStore("autonav/ddppo/rollout", store), threshold, min_steps, ctx.world_size)

    def collect(self, collector: RolloutCollector) -> tuple[Rollout, list[EpisodeRecord]]:
        """``collector.collect()`` stopped early once enough ranks have finished theirs."""
        key = str(self._rollouts)
        self._rollouts += 1

        def stop(steps_done: int) -> bool:
            return steps_done >= self.min_steps and self.store.add(key, 0) >= self.needed

        try:
            return collector.collect(stop=stop)
        finally:
            self.store.add(key, 1)


def _stack(observations: Sequence[Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """List of single (unbatched) Dict observations -> one batched Dict observation."""
    return {key: np.stack([np.asarray(o[key]) for o in observations]) for key in observations[0]}


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


__all__ = ["EpisodeRecord", "Rollout", "RolloutCollector", "RolloutPreemption"]
