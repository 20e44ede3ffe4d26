"""Scoring a DSAC agent: Success, SPL and the seed's path length against the shortest path.

The seed measures an agent by its average path length in steps (Tables 1 and 3), an episode that never
reaches the target counting its whole step budget; the reference is the shortest path's length. Here the
reference of an episode is the shortest-path expert's own step count from the same start
(:func:`autonav.dsac.targets.expert_steps`), added to every episode record as ``expert_steps`` beside the
agent's ``steps`` (and ``expert_success``: whether the expert got there within the step limit).
:func:`path_summary` gives the means with 95% CIs and ``path_ratio``, the ratio of the mean path length to the
mean shortest path (the seed's "52.7 against 13.1").

:class:`DSACBatchPolicy` is the agent as an :class:`autonav.evaluation.BatchPolicy`: one batched forward for
all env slots per step, each slot's goal embedding computed once per episode and its LSTM state reset at the
episode's start; an episode in a scene without a head is refused before anything runs.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from autonav.dsac.model import GOAL_KEYS, VIEW_KEYS, SiameseActorCritic, act, images_of
from autonav.dsac.targets import SceneSims, check_episode_scenes, expert_steps
from autonav.envs import ImageNavConfig
from autonav.episodes import Episode
from autonav.evaluation import EvalResult, evaluate_batched
from autonav.metrics import EpisodeMetrics, aggregate, mean_ci95


class DSACBatchPolicy:
    """The agent acting for ``N`` env slots at once (module docstring); ``temperature`` 0 is argmax, else each
    episode samples with its own generator seeded by ``(seed, episode id)``."""

    def __init__(self, model: SiameseActorCritic, temperature: float = 0.0, seed: int = 0) -> None:
        self.model, self.temperature, self.seed = model, float(temperature), int(seed)
        self.begin(0)

    def begin(self, num_envs: int) -> None:
        self.state = self.model.initial_state(num_envs)
        self.scene = torch.zeros(num_envs, dtype=torch.long)
        self.fresh = torch.ones(num_envs, dtype=torch.bool)
        self.goal: torch.Tensor | None = None
        self.generators: list[torch.Generator | None] = [None] * num_envs

    def start_episode(self, slot: int, episode: Episode) -> None:
        """The slot starts ``episode``: its head, a fresh LSTM state and goal embedding, its own sampler."""
        self.scene[slot] = self.model.scene_index(episode.scene_id)
        self.fresh[slot] = True
        if self.temperature > 0:
            gen = torch.Generator()
            gen.manual_seed(self.seed * 1_000_003 + zlib.crc32(episode.episode_id.encode()))
            self.generators[slot] = gen

    @torch.no_grad()
    def act(self, obs: Mapping[str, np.ndarray], slots: slice | None = None) -> np.ndarray:
        sl = slots if slots is not None else slice(0, len(self.scene))
        model = self.model
        view = model.embed(images_of(obs, VIEW_KEYS))
        if self.goal is None:
            self.goal = view.new_zeros(len(self.scene), view.shape[-1])
        fresh = self.fresh[sl].nonzero(as_tuple=True)[0]
        if len(fresh):
            goal_images = images_of({k: np.asarray(obs[k])[fresh.numpy()] for k in GOAL_KEYS}, GOAL_KEYS)
            self.goal[sl][fresh] = model.embed(goal_images)
        masks = (~self.fresh[sl]).float()
        out = model.heads_step(model.fuse(view, self.goal[sl]), self.scene[sl], self.state[sl], masks)
        self.state[sl] = out.state
        self.fresh[sl] = False
        if self.temperature <= 0:
            return out.logits.argmax(-1).numpy()
        actions = [int(act(out.logits[i:i + 1], self.temperature, self.generators[sl.start + i])[0])
                   for i in range(out.logits.shape[0])]
        return np.asarray(actions, dtype=np.int64)


def with_expert_steps(records: Sequence[EpisodeMetrics], episodes: Sequence[Episode], success_distance: float,
                      max_steps: int, sims: SceneSims, cache: dict[str, int] | None = None) -> list[EpisodeMetrics]:
    """Each record with ``expert_steps`` (the reference path length) and ``path_ratio`` (steps / it) added."""
    cache = cache if cache is not None else {}
    by_id = {ep.episode_id: ep for ep in episodes}
    out = []
    for rec in records:
        ep = by_id[rec.episode_id]
        if ep.episode_id not in cache:
            cache[ep.episode_id] = expert_steps(sims(ep.scene_id), ep, success_distance, max_steps)
        ref = cache[ep.episode_id]
        out.append(dataclasses.replace(rec, extra={**rec.extra, "expert_steps": float(ref),
                                                   "expert_success": float(ref < max_steps),
                                                   "path_ratio": float(rec.steps) / max(ref, 1)}))
    return out


def path_summary(records: Sequence[EpisodeMetrics | Mapping[str, Any]]) -> dict[str, Any]:
    """Path length in steps (failures count their whole budget) against the shortest path, with 95% CIs.

    ``path_ratio`` is mean steps / mean expert steps (the seed's comparison); ``episode_ratio`` the mean of
    the per-episode ratios; ``success_ratio`` that mean over successful episodes only. Episodes the expert
    itself does not finish (its greedy rule can circle at a few poses) have no reference and are left out of
    all of them; ``expert_failures`` counts them.
    """
    every = [r.as_dict() if isinstance(r, EpisodeMetrics) else dict(r) for r in records]
    rows = [r for r in every if r.get("expert_success", 1.0)]
    steps = [float(r["steps"]) for r in rows]
    ref = [float(r["expert_steps"]) for r in rows]
    ratio = [float(r["path_ratio"]) for r in rows]
    won = [float(r["path_ratio"]) for r in rows if r["success"]]
    mean_ref = float(np.mean(ref)) if ref else float("nan")
    return {"steps": mean_ci95(steps), "expert_steps": mean_ci95(ref),
            "path_ratio": float(np.mean(steps)) / mean_ref if ref and mean_ref > 0 else float("nan"),
            "episode_ratio": mean_ci95(ratio), "success_ratio": mean_ci95(won),
            "expert_failures": len(every) - len(rows)}


def headline_means(records: Sequence[EpisodeMetrics]) -> dict[str, float]:
    """The validation means a stage records: success, SPL, SoftSPL, steps, expert steps and their ratio."""
    summary, paths = aggregate(records), path_summary(records)
    return {"success": summary["success"]["mean"], "spl": summary["spl"]["mean"],
            "soft_spl": summary["soft_spl"]["mean"], "steps": paths["steps"]["mean"],
            "expert_steps": paths["expert_steps"]["mean"], "path_ratio": paths["path_ratio"]}


def evaluate_dsac(model: SiameseActorCritic, episodes: Sequence[Episode], env_config: ImageNavConfig, *,
                  temperature: float = 0.0, seed: int = 0, envs: int = 8, workers: int = 0, split: str = "train",
                  sims: SceneSims | None = None, cache: dict[str, int] | None = None,
                  progress: Callable[[int], None] | None = None, where: str = "episodes") -> EvalResult:
    """Play ``episodes`` with the agent (``envs`` side by side in ``workers`` processes, 0: here) and score them,
    the reference path length included. Episodes in a scene without a head are refused first."""
    check_episode_scenes(episodes, model.scenes, where)
    model.eval()
    policy = DSACBatchPolicy(model, temperature, seed)
    result = evaluate_batched(policy, episodes, "imagenav", env_config, split=split, num_envs=envs,
                              num_workers=workers, progress=progress)
    own = sims is None
    sims = sims if sims is not None else SceneSims(env_config.sim)
    try:
        records = with_expert_steps(result.records, episodes, env_config.success_distance, env_config.max_steps,
                                    sims, cache)
    finally:
        if own:
            sims.close()
    return EvalResult(records, aggregate(records), result.trajectories)


__all__ = ["DSACBatchPolicy", "evaluate_dsac", "headline_means", "path_summary", "with_expert_steps"]
