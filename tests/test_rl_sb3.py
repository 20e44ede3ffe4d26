"""SearchedEncoderExtractor: same encoder input as our rollouts in both SB3 layouts, frozen encoder, and a
short SB3 PPO run with it; also with the real SplitNet baseline encoder of the search space."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.preprocessing import preprocess_obs
from torch import nn

from autonav.policy import POINTGOAL_KEY, encode_pointgoal, observations_to_image
from autonav.rl import SearchedEncoderExtractor
from stand_ins import TinyEncoder

SIZE = 16


def _space(channels_first: bool = False, size: int = SIZE) -> spaces.Dict:
    rgb = (3, size, size) if channels_first else (size, size, 3)
    return spaces.Dict(
        {
            "rgb": spaces.Box(0, 255, rgb, np.uint8),
            "depth": spaces.Box(0.0, 1.0, (size, size, 1), np.float32),
            POINTGOAL_KEY: spaces.Box(-np.inf, np.inf, (2,), np.float32),
        }
    )


class GoalEnv(gym.Env):
    """Random frames and goal sensor; reward for action 0. Enough to drive SB3's PPO through the extractor."""

    def __init__(self) -> None:
        self.observation_space = _space()
        self.action_space = spaces.Discrete(3)
        self._t = 0

    def _obs(self) -> dict[str, np.ndarray]:
        space = self.observation_space
        return {k: np.asarray(space[k].sample()) for k in ("rgb", "depth")} | {
            POINTGOAL_KEY: self.np_random.normal(size=2).astype(np.float32)
        }

    def reset(self, *, seed: int | None = None, options: Any = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self.observation_space.seed(seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action: int) -> tuple[dict, float, bool, bool, dict]:
        self._t += 1
        return self._obs(), float(action == 0), False, self._t >= 8, {}


def _raw_batch(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "rgb": rng.integers(0, 256, (n, SIZE, SIZE, 3), dtype=np.uint8),
        "depth": rng.random((n, SIZE, SIZE, 1), dtype=np.float32),
        POINTGOAL_KEY: rng.normal(size=(n, 2)).astype(np.float32),
    }


def _reference(encoder: nn.Module, raw: dict[str, np.ndarray]) -> torch.Tensor:
    """What our own rollouts feed the policy: encoder(observations_to_image) and the encoded goal."""
    with torch.no_grad():
        feature = encoder(observations_to_image(raw)).feature
    return torch.cat([feature, encode_pointgoal(torch.as_tensor(raw[POINTGOAL_KEY]))], dim=1)


@pytest.mark.parametrize("channels_first", [False, True])
def test_extractor_matches_our_observation_convention(channels_first: bool) -> None:
    torch.manual_seed(0)
    encoder = TinyEncoder(dim=6).eval()
    space = _space(channels_first)
    extractor = SearchedEncoderExtractor(space, encoder)
    assert extractor.encoder_dim == 6 and extractor.features_dim == 6 + 3
    raw = _raw_batch(3)
    fed = dict(raw)
    if channels_first:  # as SB3's VecTransposeImage delivers it
        fed["rgb"] = np.transpose(raw["rgb"], (0, 3, 1, 2))
    obs = preprocess_obs({k: torch.as_tensor(v) for k, v in fed.items()}, space, normalize_images=True)
    torch.testing.assert_close(extractor(obs), _reference(encoder, raw))

    unnormalised = SearchedEncoderExtractor(space, encoder, normalize_images=False)
    obs_255 = preprocess_obs({k: torch.as_tensor(v) for k, v in fed.items()}, space, normalize_images=False)
    torch.testing.assert_close(unnormalised(obs_255), _reference(encoder, raw))


def test_extractor_projection_and_freeze() -> None:
    torch.manual_seed(0)
    encoder = TinyEncoder(dim=6)
    extractor = SearchedEncoderExtractor(_space(), encoder, features_dim=10).train()
    assert extractor.features_dim == 13 and not encoder.training  # frozen encoder kept in eval mode
    obs = preprocess_obs({k: torch.as_tensor(v) for k, v in _raw_batch(2).items()}, _space())
    extractor(obs).sum().backward()
    assert all(p.grad is None for p in encoder.parameters())
    assert all(p.grad is not None for p in extractor.projection.parameters())
    assert all(p.requires_grad for p in encoder.parameters())  # the shared module itself is not modified

    from stable_baselines3.common.policies import ActorCriticPolicy

    before = {k: v.clone() for k, v in encoder.state_dict().items()}
    extractor.apply(ActorCriticPolicy.init_weights)  # what SB3 does to its features extractor
    assert all(torch.equal(before[k], v) for k, v in encoder.state_dict().items())

    trainable = SearchedEncoderExtractor(_space(), TinyEncoder(dim=6), freeze=False).train()
    trainable(obs).sum().backward()
    assert trainable.encoder.training and all(p.grad is not None for p in trainable.encoder.parameters())

    with pytest.raises(ValueError, match="rgb"):
        bad = spaces.Dict({"rgb": spaces.Box(0, 255, (SIZE, SIZE, 2), np.uint8), "depth": _space()["depth"]})
        SearchedEncoderExtractor(bad, TinyEncoder(dim=6))


def test_sb3_ppo_runs_with_frozen_extractor() -> None:
    torch.manual_seed(0)
    encoder = TinyEncoder(dim=6)
    before = {k: v.clone() for k, v in encoder.state_dict().items()}
    model = PPO(
        "MultiInputPolicy",
        GoalEnv(),
        n_steps=16,
        batch_size=8,
        n_epochs=1,
        seed=0,
        device="cpu",
        policy_kwargs={
            "features_extractor_class": SearchedEncoderExtractor,
            "features_extractor_kwargs": {"encoder": encoder, "features_dim": 8},
        },
    )
    model.learn(total_timesteps=32)
    extractor = model.policy.features_extractor
    assert isinstance(extractor, SearchedEncoderExtractor) and extractor.channels_first["rgb"]  # env was transposed
    after = extractor.encoder.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_extractor_with_real_baseline_encoder() -> None:
    search_space = pytest.importorskip("autonav.search_space")
    size = 32
    encoder = search_space.build_encoder(search_space.baseline_architecture(4, image_size=size), 16).eval()
    extractor = SearchedEncoderExtractor(_space(size=size), encoder)
    assert extractor.features_dim == 16 + 3
    rng = np.random.default_rng(0)
    raw = {
        "rgb": rng.integers(0, 256, (2, size, size, 3), dtype=np.uint8),
        "depth": rng.random((2, size, size, 1), dtype=np.float32),
        POINTGOAL_KEY: rng.normal(size=(2, 2)).astype(np.float32),
    }
    obs = preprocess_obs({k: torch.as_tensor(v) for k, v in raw.items()}, _space(size=size))
    torch.testing.assert_close(extractor(obs), _reference(encoder, raw))
