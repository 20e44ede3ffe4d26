"""A searched encoder as an SB3 features extractor, so SB3 / sb3-contrib algorithms can use it as is.

    policy_kwargs = dict(
        features_extractor_class=SearchedEncoderExtractor,
        features_extractor_kwargs=dict(encoder=encoder, features_dim=256),
    )
    PPO("MultiInputPolicy", env, policy_kwargs=policy_kwargs)

What SB3 hands the extractor (``preprocess_obs``): a uint8 image key (``rgb``; every image key of the
SB3-ready envs, :class:`autonav.envs.SB3ImageObservations`) arrives as float divided by 255 - and
channels-first if the algorithm wrapped the env in ``VecTransposeImage``, which it does for channels-last
image spaces; a float32 key (``depth`` of the plain envs) arrives unchanged. The extractor reads the dtype
and layout of each key from the observation space it is given, so every case builds the same
``[B, C, H, W]`` input as :func:`autonav.policy.observations_to_image` does for our own rollouts (rgb and
depth in [0, 1], normals in [-1, 1]).

ImageNav: the goal picture (``imagegoal``, with ``imagegoal_depth`` for an RGB-D encoder) goes through the
*same* encoder module and projection as the view, a siamese embedding as in every image-goal method of the
seeds; the feature is ``[view embedding, goal embedding]``, twice the visual width, instead of the goal's
raw pixels (12,288 numbers at 64 x 64).

The other keys of the Dict space (e.g. ``pointgoal_with_gps_compass``) are flattened and appended, as SB3's
``CombinedExtractor`` does, so the policy sees the goal; the PointNav sensor goes through
:func:`autonav.policy.encode_pointgoal` first (cos / sin of the angle, continuous at +-pi).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import Tensor, nn

from autonav.envs.imagenav import IMAGEGOAL_DEPTH_KEY, IMAGEGOAL_KEY
from autonav.policy import POINTGOAL_KEY, encode_pointgoal

_CHANNELS = {"rgb": 3, "depth": 1, "normals": 3}
#: The goal sensor that stands for each encoder channel (ImageNav's goal picture has no normals).
GOAL_KEYS: dict[str, str] = {"rgb": IMAGEGOAL_KEY, "depth": IMAGEGOAL_DEPTH_KEY}
_SIGNED = frozenset({"normals"})
"""Channels in [-1, 1]: their uint8 form (``SB3ImageObservations``) is mapped back from [0, 1]."""


class SearchedEncoderExtractor(BaseFeaturesExtractor):
    """``encoder`` (any module returning ``.feature [B, D]``) on the Dict space's image keys - and, for
    ImageNav, on the goal picture with the same weights - plus its other keys.

    Args:
        observation_space: the Dict space SB3 passes (possibly with transposed image keys).
        encoder: e.g. ``autonav.search_space.build_encoder(arch, D)``; its ``D`` is found by one dummy forward.
        features_dim: width of one visual embedding; if it differs from ``D`` a ``Linear + ReLU`` maps ``D`` to
            it (None: keep ``D``). ``self.features_dim`` is that width, twice with an image goal, plus the
            appended non-image keys.
        channels: image keys, stacked in this order (must match the encoder's training, default rgb + depth).
        normalize_images: the SB3 policy's own flag; if False, uint8 keys arrive in [0, 255] and are divided here.
        freeze: run the encoder under no-grad and keep it in eval mode (Stage 3 of the paper); its
            parameters are not modified, so a shared encoder stays usable elsewhere.

    The encoder module is used as is, not copied; SB3's weight init (``apply``) skips it, so its trained
    weights survive ``PPO("MultiInputPolicy", ...)``. Frozen, its parameters are still in SB3's optimiser
    but never get a gradient, so Adam leaves them (and their weight decay) alone.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        encoder: nn.Module,
        features_dim: int | None = None,
        channels: Sequence[str] = ("rgb", "depth"),
        normalize_images: bool = True,
        freeze: bool = True,
    ) -> None:
        if not isinstance(observation_space, spaces.Dict):
            raise TypeError(f"SearchedEncoderExtractor needs a Dict observation space, got {observation_space}")
        super().__init__(observation_space, features_dim=1)  # the real size is set below
        self.channels = tuple(channels)
        self.normalize_images = normalize_images
        self.freeze = freeze
        self.encoder = encoder
        self.goal_keys: tuple[str, ...] = ()
        if IMAGEGOAL_KEY in observation_space.spaces:
            self.goal_keys = _goal_keys(observation_space, self.channels)
        image_keys = (*self.channels, *self.goal_keys)
        self.channels_first = {key: _is_channels_first(observation_space, key) for key in image_keys}
        self.uint8 = {key: observation_space[key].dtype == np.uint8 for key in image_keys}
        self.extra_keys = tuple(sorted(k for k in observation_space.spaces if k not in image_keys))

        with torch.no_grad():
            dummy = {k: torch.as_tensor(observation_space[k].sample()[None]).float() for k in self.channels}
            was_training = encoder.training
            encoder.eval()
            encoder_dim = int(encoder(self._image(dummy, self.channels)).feature.shape[1])
            encoder.train(was_training)
        self.encoder_dim = encoder_dim
        visual_dim = encoder_dim if features_dim is None else int(features_dim)
        self.projection: nn.Module = (
            nn.Identity() if visual_dim == encoder_dim else nn.Sequential(nn.Linear(encoder_dim, visual_dim), nn.ReLU())
        )
        self.visual_dim = visual_dim
        extra_dim = sum(_extra_dim(observation_space[k], k) for k in self.extra_keys)
        self._features_dim = visual_dim * (2 if self.goal_keys else 1) + extra_dim
        if freeze:
            self.encoder.eval()

    def apply(self, fn: Callable[[nn.Module], None]) -> SearchedEncoderExtractor:
        """As ``nn.Module.apply`` but never into the encoder: it is pretrained (Stage 1), and SB3's policies
        ``apply`` their orthogonal init to the features extractor, which would silently overwrite it."""
        for child in self.children():
            if child is not self.encoder:
                child.apply(fn)
        fn(self)
        return self

    def train(self, mode: bool = True) -> SearchedEncoderExtractor:
        """As ``nn.Module.train``, but a frozen encoder stays in eval mode (no BatchNorm statistics drift)."""
        super().train(mode)
        if self.freeze:
            self.encoder.eval()
        return self

    def _image(self, observations: dict[str, Tensor], keys: Sequence[str]) -> Tensor:
        """``keys`` (one per encoder channel) -> ``[B, C, H, W]`` float in the :func:`observations_to_image`
        convention."""
        parts = []
        for channel, key in zip(self.channels, keys, strict=True):
            x = observations[key].float()
            if not self.channels_first[key]:
                x = x.permute(0, 3, 1, 2)
            if self.uint8[key]:
                if not self.normalize_images:
                    x = x / 255.0
                if channel in _SIGNED:
                    x = 2.0 * x - 1.0
            parts.append(x)
        return torch.cat(parts, dim=1)

    def forward(self, observations: dict[str, Tensor]) -> Tensor:
        """``[view embedding, goal embedding (ImageNav), other keys]``; view and goal share one encoder pass."""
        image = self._image(observations, self.channels)
        batch = image.shape[0]
        if self.goal_keys:  # one pass over view and goal: same weights, and half the calls
            image = torch.cat([image, self._image(observations, self.goal_keys)], dim=0)
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.freeze):
            feature = self.encoder(image).feature
        embedded = self.projection(feature)
        parts = [embedded[:batch]] + ([embedded[batch:]] if self.goal_keys else [])
        for key in self.extra_keys:
            x = observations[key].float()
            parts.append(encode_pointgoal(x) if key == POINTGOAL_KEY else x.flatten(1))
        return torch.cat(parts, dim=1)


def _goal_keys(observation_space: spaces.Dict, channels: Sequence[str]) -> tuple[str, ...]:
    """The goal sensors standing for ``channels``; a channel without one is refused with what to change."""
    keys = []
    for channel in channels:
        key = GOAL_KEYS.get(channel)
        if key is None or key not in observation_space.spaces:
            hint = ("build ImageNav with ImageNavConfig(goal_depth=True) (autonav/ImageNav-SB3-v0 does)"
                    if channel == "depth" else "use an encoder of rgb and depth only")
            raise ValueError(f"observation space has {IMAGEGOAL_KEY!r} but no goal sensor for the encoder's "
                             f"{channel!r} channel, so the goal cannot go through the same encoder: {hint}")
        keys.append(key)
    return tuple(keys)


def _is_channels_first(observation_space: spaces.Dict, key: str) -> bool:
    """Layout of an image key from its space: ``[C, H, W]`` (SB3's ``VecTransposeImage``) or ``[H, W, C]``."""
    channel = next((c for c, goal in GOAL_KEYS.items() if goal == key), key)
    if channel not in _CHANNELS:
        raise ValueError(f"unknown image channel {key!r} (known: {', '.join(_CHANNELS)})")
    if key not in observation_space.spaces:
        raise KeyError(f"observation space has no {key!r} (have: {', '.join(observation_space.spaces)})")
    shape = observation_space[key].shape
    c = _CHANNELS[channel]
    if shape is None or len(shape) != 3 or c not in (shape[0], shape[-1]):
        raise ValueError(f"observation {key!r}: expected [H, W, {c}] or [{c}, H, W], got {shape}")
    return shape[-1] != c


def _extra_dim(space: spaces.Space, key: str) -> int:
    """Width a non-image key adds: Box flattened (the PointNav sensor: encode_pointgoal's 3), Discrete one-hot
    (SB3's ``preprocess_obs`` one-hot encodes it, e.g. the ``prev_action`` sensor)."""
    if isinstance(space, spaces.Discrete):
        return int(space.n)
    if not isinstance(space, spaces.Box):
        raise ValueError(f"observation {key!r}: only Box and Discrete spaces can be appended, got {space}")
    return 3 if key == POINTGOAL_KEY else int(torch.Size(space.shape).numel())


__all__ = ["GOAL_KEYS", "SearchedEncoderExtractor"]
