"""Encoder + recurrent policy on raw observations, for rollouts and evaluation.

The policy is trained on encoder features; an :class:`Agent` glues a (usually frozen) visual encoder in
front of it so that env observations can be fed directly.

**Observation normalisation** (the one convention every stage that feeds an encoder must share; use
:func:`observations_to_image`):

* ``rgb``: uint8 ``[N, H, W, 3]`` -> float ``[N, 3, H, W]`` in ``[0, 1]`` (divided by 255);
* ``depth``: float ``[N, H, W, 1]`` already normalised to ``[0, 1]`` by the env -> ``[N, 1, H, W]`` as is;
* ``normals`` (optional sensor): float ``[N, H, W, 3]`` unit vectors in ``[-1, 1]`` -> ``[N, 3, H, W]`` as is.

Channels are concatenated in the order of ``channels`` (default ``("rgb", "depth")``: 4 channels).
A single unbatched observation ``[H, W, C]`` is accepted and gets a batch dimension of 1.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from autonav.policy.recurrent import ActResult, PolicyOutput, RecurrentPolicy, encode_pointgoal

_CHANNELS = {"rgb": 3, "depth": 1, "normals": 3}
POINTGOAL_KEY = "pointgoal_with_gps_compass"
RGBD: tuple[str, ...] = ("rgb", "depth")
"""The seed's encoder input, what every frame and demonstration store holds and every agent reads."""


def num_input_channels(channels: Sequence[str]) -> int:
    """Encoder ``in_channels`` for the given observation keys (e.g. 4 for rgb + depth)."""
    unknown = [c for c in channels if c not in _CHANNELS]
    if unknown:
        raise ValueError(f"unknown image channel {unknown[0]!r} (known: {', '.join(_CHANNELS)})")
    return sum(_CHANNELS[c] for c in channels)


IN_CHANNELS: int = num_input_channels(RGBD)
"""Encoder ``in_channels`` of :data:`RGBD` input (4)."""


def observations_to_image(
    observations: Mapping[str, Any],
    channels: Sequence[str] = RGBD,
    device: torch.device | str | None = None,
) -> Tensor:
    """Stack image sensors into the encoder input ``[N, C, H, W]`` float32 (normalisation: module doc)."""
    parts = []
    for key in channels:
        if key not in _CHANNELS:
            raise ValueError(f"unknown image channel {key!r} (known: {', '.join(_CHANNELS)})")
        if key not in observations:
            raise KeyError(f"observation {key!r} missing (have: {', '.join(observations)})")
        x = torch.as_tensor(observations[key])
        if x.dim() == 3:
            x = x.unsqueeze(0)
        if x.dim() != 4 or x.shape[-1] != _CHANNELS[key]:
            raise ValueError(f"observation {key!r}: expected [N, H, W, {_CHANNELS[key]}], got {tuple(x.shape)}")
        x = x.to(device) if device is not None else x
        x = x.float() / 255.0 if key == "rgb" else x.float()
        parts.append(x.permute(0, 3, 1, 2))
    return torch.cat(parts, dim=1).contiguous()


def pointgoal_from_observations(observations: Mapping[str, Any], device: torch.device | str | None = None) -> Tensor:
    """Goal vector ``[N, 3]`` from the PointNav sensor ``[N, 2]`` via :func:`encode_pointgoal`."""
    if POINTGOAL_KEY not in observations:
        raise KeyError(f"observation {POINTGOAL_KEY!r} missing (have: {', '.join(observations)})")
    goal = torch.as_tensor(observations[POINTGOAL_KEY])
    if goal.dim() == 1:
        goal = goal.unsqueeze(0)
    return encode_pointgoal(goal.to(device) if device is not None else goal)


class Agent(nn.Module):
    """Visual encoder (any module returning an object with ``.feature [N, D]``) followed by the policy.

    ``freeze_encoder=True`` (Stages 2-3 of the paper) runs the encoder under ``no_grad``; the encoder's
    parameters are left untouched (it may be shared), so give the optimiser ``agent.policy.parameters()``.
    ``goal_fn`` maps observations to the goal vector (default: PointNav's :func:`pointgoal_from_observations`).
    """

    def __init__(
        self,
        encoder: nn.Module,
        policy: RecurrentPolicy,
        channels: Sequence[str] = ("rgb", "depth"),
        freeze_encoder: bool = True,
        goal_fn: Callable[[Mapping[str, Any], torch.device], Tensor] | None = None,
    ) -> None:
        super().__init__()
        num_input_channels(channels)  # validates the names early
        self.encoder = encoder
        self.policy = policy
        self.channels = tuple(channels)
        self.freeze_encoder = freeze_encoder
        self.goal_fn = goal_fn or pointgoal_from_observations

    def _device(self) -> torch.device:
        return self.policy.actor.weight.device

    def features(self, observations: Mapping[str, Any]) -> Tensor:
        """Encoder feature ``[N, D]`` of the observations' image channels."""
        image = observations_to_image(observations, self.channels, self._device())
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.freeze_encoder):
            out = self.encoder(image)
        feature = out.feature
        if feature.dim() != 2 or feature.shape[1] != self.policy.feature_dim:
            raise ValueError(
                f"encoder feature: expected [N, {self.policy.feature_dim}], got {tuple(feature.shape)}"
            )
        return feature

    def encode_step(self, observations: Mapping[str, Any], masks: Tensor) -> tuple[Tensor, Tensor]:
        """What the policy consumes for one step of ``N`` envs: ``(features [N, D], goals [N, G])``.

        ``masks`` (0 = the observation starts an episode) is unused here; an agent with per-episode
        perception state (:class:`autonav.topological.TopologicalAgent`) resets it there. Rollouts call
        this exactly once per observation.
        """
        return self.features(observations), self.goal_fn(observations, self._device())

    def encode_terminal(self, observations: Mapping[str, Any], env_index: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`encode_step` for the terminal observations of the envs ``env_index``, without side effects."""
        return self.features(observations), self.goal_fn(observations, self._device())

    def forward_step(
        self, observations: Mapping[str, Any], prev_action: Tensor, hidden: Tensor, masks: Tensor
    ) -> PolicyOutput:
        """:meth:`RecurrentPolicy.forward_step` on raw observations."""
        device = self._device()
        return self.policy.forward_step(
            self.features(observations),
            self.goal_fn(observations, device),
            prev_action.to(device),
            hidden,
            masks.to(device),
        )

    def act(
        self,
        observations: Mapping[str, Any],
        prev_action: Tensor,
        hidden: Tensor,
        masks: Tensor,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> ActResult:
        """:meth:`RecurrentPolicy.act` on raw observations (one step of ``N`` envs)."""
        device = self._device()
        return self.policy.act(
            self.features(observations),
            self.goal_fn(observations, device),
            prev_action.to(device),
            hidden,
            masks.to(device),
            deterministic=deterministic,
            generator=generator,
        )
