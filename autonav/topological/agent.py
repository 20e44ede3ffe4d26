"""The topological-memory agent: F_vis + the memory module + the navigation module, on raw observations.

Per step of ``B`` environments (:meth:`TopologicalAgent.encode_step`):

1. ``s_t = F_vis(o_t)``, the searched (or any) encoder from an architecture JSON - the plug point;
2. at an episode start, the goal picture is encoded once: ``s_goal = F_vis(o_goal)``, ``e_goal = F_CNN(o_goal)``;
3. ``e_t = F_CNN(o_t)`` is localised in the env's graph memory by F_Loc (TM-Eq. 1), which adds or updates a node;
4. the policy's context vector packs ``s_goal``, ``e_goal`` and the memory (:meth:`TopologicalPolicy.pack_context`).

The agent implements the two hooks :class:`autonav.rl.RolloutCollector` calls (``encode_step`` once per
observation, ``encode_terminal`` for truncated episodes' last observations without touching the memory), so
the repository's recurrent PPO trains it unchanged. Everything perceptual - F_vis, F_CNN and F_Loc - is
frozen (``self.encoder`` holds them, which is what PPO's frozen-encoder checks look at); only the
navigation module learns in imitation and PPO.

One agent object carries the per-env memories of one batch of environments at a time; ``encode_step``
rebuilds them when the batch size changes and resets an env's memory where its mask is 0.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from autonav.envs.imagenav import IMAGEGOAL_DEPTH_KEY, IMAGEGOAL_KEY
from autonav.errors import ConfigError
from autonav.policy import RGBD, observations_to_image
from autonav.topological.localization import LocalizationNet
from autonav.topological.memory import GraphMemory, MemorySnapshot, MemoryUpdate
from autonav.topological.navigation import TopologicalPolicy



def goal_images(observations: Mapping[str, Any], device: torch.device | str | None = None) -> Tensor:
    """The goal picture as encoder input ``[B, 4, H, W]`` (RGB-D, the same normalisation as the view)."""
    missing = [k for k in (IMAGEGOAL_KEY, IMAGEGOAL_DEPTH_KEY) if k not in observations]
    if missing:
        raise KeyError(f"observation {missing[0]!r} missing: the topological agent needs ImageNav with goal_depth=True")
    check_goal_image(observations)
    return observations_to_image({"rgb": observations[IMAGEGOAL_KEY], "depth": observations[IMAGEGOAL_DEPTH_KEY]},
                                 RGBD, device)


def check_goal_image(observations: Mapping[str, Any]) -> None:
    """One-line :class:`ConfigError` unless the goal picture has the view's size and channels: it goes through
    the same F_vis (and F_CNN) as the view, so it must be an image those encoders take."""
    for goal_key, view_key in ((IMAGEGOAL_KEY, "rgb"), (IMAGEGOAL_DEPTH_KEY, "depth")):
        if view_key not in observations:
            continue
        goal, view = tuple(np.shape(observations[goal_key])), tuple(np.shape(observations[view_key]))
        if goal != view:
            raise ConfigError(f"{goal_key}: the goal image must have the view's size and channels {list(view[-3:])} "
                              f"(H, W, C), got {list(goal[-3:])}")


class TopologicalAgent(nn.Module):
    """F_vis, the (optional) localisation network and the navigation policy, with the live graph memories.

    Args:
        vis_encoder: F_vis, any module returning ``.feature [N, D]`` (e.g. ``build_encoder(arch, D)``).
        localization: F_CNN + F_Loc; None for the memory-less baseline (``policy.config.use_memory`` False).
        policy: the navigation module.
        threshold: epsilon of TM-Eq. 1 for the memory's localisation.
    """

    pipelines = False
    """One memory batch for all envs: :class:`autonav.rl.RolloutCollector` may not split them into groups."""

    def __init__(self, vis_encoder: nn.Module, localization: LocalizationNet | None, policy: TopologicalPolicy,
                 threshold: float) -> None:
        super().__init__()
        if policy.config.use_memory and localization is None:
            raise ValueError("TopologicalAgent: a policy with memory needs the localisation network")
        modules: dict[str, nn.Module] = {"vis": vis_encoder}
        if localization is not None:
            modules["loc"] = localization
        self.encoder = nn.ModuleDict(modules)
        """The frozen perception: ``vis`` (F_vis) and ``loc`` (F_CNN + F_Loc)."""
        self.policy = policy
        self.threshold = float(threshold)
        self.freeze_encoder = True
        self.channels = RGBD
        self.memory: GraphMemory | None = None
        self.last_update: MemoryUpdate | None = None
        """What the last :meth:`encode_step` did to the memories (node added / localised, eviction)."""
        self._goal_feature: Tensor | None = None
        self._goal_embedding: Tensor | None = None
        self.goal_head: nn.Module | None = None
        """The goal-reached head (:mod:`autonav.topological.goal_head`); None: not trained."""
        self.stop_rule = "policy"
        """``policy`` (the policy's own STOP) or ``goal_head`` (:func:`~autonav.topological.goal_head.choose_action`)."""
        self.stop_threshold = 0.5
        self.last_embedding: Tensor | None = None
        """``e_t`` of the last :meth:`encode_step` (``[B, 0]`` without memory): for the goal head and diagnostics."""

    @property
    def use_memory(self) -> bool:
        return bool(self.policy.config.use_memory)

    @property
    def localization(self) -> LocalizationNet | None:
        return self.encoder["loc"] if "loc" in self.encoder else None  # type: ignore[return-value]

    def _device(self) -> torch.device:
        return self.policy.actor.weight.device

    # -- perception ------------------------------------------------------------------------------------
    @torch.no_grad()
    def visual_features(self, images: Tensor) -> Tensor:
        """``s = F_vis(images)`` ``[N, D]``."""
        feature = self.encoder["vis"](images).feature
        if feature.dim() != 2 or feature.shape[1] != self.policy.feature_dim:
            raise ValueError(f"F_vis feature: expected [N, {self.policy.feature_dim}], got {tuple(feature.shape)}")
        return feature

    @torch.no_grad()
    def embeddings(self, images: Tensor) -> Tensor:
        """``e = F_CNN(images)`` ``[N, d]`` (``[N, 0]`` for the memory-less agent)."""
        loc = self.localization
        if loc is None:
            return images.new_zeros(images.shape[0], 0)
        return loc.embed(images)

    def _similarity(self, nodes: Tensor, e_t: Tensor) -> Tensor:
        assert self.localization is not None
        return self.localization.similarity(nodes, e_t)

    def _ensure_batch(self, batch: int, starts: Tensor) -> Tensor:
        """(Re)build the per-env state for ``batch`` envs; every env starts over when the size changed."""
        device = self._device()
        if self._goal_feature is None or self._goal_feature.shape[0] != batch:
            self._goal_feature = torch.zeros(batch, self.policy.feature_dim, device=device)
            self._goal_embedding = torch.zeros(batch, self.policy.embed_dim, device=device)
            if self.use_memory:
                self.memory = GraphMemory(batch, self.policy.capacity, self.policy.embed_dim, self.threshold, device)
            return torch.ones(batch, dtype=torch.bool, device=device)
        return starts

    # -- the rollout hooks -----------------------------------------------------------------------------
    @torch.no_grad()
    def encode_step(self, observations: Mapping[str, Any], masks: Tensor) -> tuple[Tensor, Tensor]:
        """``(s_t [B, D], context [B, G])`` for one step; updates the memories (module docstring)."""
        device = self._device()
        images = observations_to_image(observations, self.channels, device)
        features = self.visual_features(images)
        starts = self._ensure_batch(images.shape[0], torch.as_tensor(masks, device=device) == 0)
        assert self._goal_feature is not None and self._goal_embedding is not None
        if bool(starts.any()):
            goals = goal_images(observations, device)[starts]
            self._goal_feature[starts] = self.visual_features(goals)
            self._goal_embedding[starts] = self.embeddings(goals)
        snapshot = None
        if self.use_memory:
            assert self.memory is not None
            self.memory.reset(starts)
            self.last_embedding = self.embeddings(images)
            self.last_update = self.memory.update(self.last_embedding, self._similarity)
            snapshot = self.memory.snapshot()
        return features, self.policy.pack_context(self._goal_feature, self._goal_embedding, snapshot)

    @torch.no_grad()
    def encode_terminal(self, observations: Mapping[str, Any], env_index: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`encode_step` for the last observations of the envs ``env_index``, on copies of their memories."""
        device = self._device()
        if self._goal_feature is None or self._goal_embedding is None:
            raise RuntimeError("encode_terminal: call encode_step first (no episode is running)")
        idx = torch.as_tensor(env_index, device=device).long().reshape(-1)
        images = observations_to_image(observations, self.channels, device)
        features = self.visual_features(images)
        snapshot: MemorySnapshot | None = None
        if self.use_memory:
            assert self.memory is not None
            trial = self.memory.select(idx)
            trial.update(self.embeddings(images), self._similarity)
            snapshot = trial.snapshot()
        return features, self.policy.pack_context(self._goal_feature[idx], self._goal_embedding[idx], snapshot)

    def goal_codes(self) -> tuple[Tensor | None, Tensor | None]:
        """``(s_goal, e_goal)`` of the running episodes (None before the first :meth:`encode_step`)."""
        return self._goal_feature, self._goal_embedding

    def reset_memory(self) -> None:
        """Forget every env's state (the next ``encode_step`` starts all episodes afresh)."""
        self.memory, self.last_update, self.last_embedding = None, None, None
        self._goal_feature, self._goal_embedding = None, None


__all__ = ["TopologicalAgent", "check_goal_image", "goal_images"]
