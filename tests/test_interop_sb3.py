"""SB3 interop (issue 28, items 2 and 3): SB3's checker is silent on the SB3-ready envs, with warnings as errors,
and the ImageNav extractor embeds the goal picture with the view's encoder (shared weights, both gradients)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.preprocessing import preprocess_obs

import autonav.envs  # noqa: F401  (registers the ids)
from autonav.envs import ImageNavConfig, PointNavConfig, SB3ImageObservations, SensorConfig
from autonav.envs.imagenav import IMAGEGOAL_DEPTH_KEY, IMAGEGOAL_KEY
from autonav.episodes import Episode, generate_episodes
from autonav.rl import SearchedEncoderExtractor
from autonav.sim.simulator import SimConfig
from stand_ins import TinyEncoder

SMALL = SimConfig(width=40, height=40)  # SB3 warns below 36 x 36
SIZE = 16


@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    return generate_episodes("val", 2, seed=5, episodes_per_scene=2)


@pytest.mark.parametrize("env_id, config", [
    ("autonav/PointNav-SB3-v0", PointNavConfig(sim=SMALL)),
    ("autonav/PointNav-SB3-v0", PointNavConfig(sim=SMALL, sensors=SensorConfig(normals=True, prev_action=True))),
    ("autonav/ImageNav-SB3-v0", None),
    ("autonav/ImageNav-SB3-v0", ImageNavConfig(sim=SMALL, goal_depth=True, sensors=SensorConfig(normals=True))),
])
def test_sb3_check_env_is_silent(env_id: str, config: object, episodes: list[Episode]) -> None:
    kwargs = {"split": "val", "episodes": episodes} | ({"config": config} if config is not None else {})
    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning of either checker fails the test
        sb3_check_env(env)
        from gymnasium.utils.env_checker import check_env

        # gymnasium's checker says this of every wrapped env, by design; anything else still fails
        warnings.filterwarnings("ignore", message=".*is different from the unwrapped version")
        check_env(env, skip_render_check=True)
    for key, space in env.observation_space.spaces.items():
        if isinstance(space, spaces.Box) and len(space.shape) == 3:
            assert space.dtype == np.uint8 and space.shape[-1] in (1, 3), key  # uint8, H x W x C
    env.close()


def test_the_plain_envs_keep_float_depth_for_our_encoder(episodes: list[Episode]) -> None:
    env = gym.make("autonav/PointNav-v0", config=PointNavConfig(sim=SMALL), split="val", episodes=episodes)
    assert env.observation_space["depth"].dtype == np.float32
    wrapped = SB3ImageObservations(env.unwrapped)
    obs, _ = env.reset(seed=0)
    quantised, _ = wrapped.reset(seed=0)
    assert quantised["depth"].dtype == np.uint8
    np.testing.assert_allclose(quantised["depth"] / 255.0, obs["depth"], atol=0.5 / 255 + 1e-7)
    np.testing.assert_array_equal(quantised["rgb"], obs["rgb"])
    env.close()


def _image_space(goal: bool, goal_depth: bool = True, size: int = SIZE, uint8_depth: bool = False) -> spaces.Dict:
    depth = spaces.Box(0, 255, (size, size, 1), np.uint8) if uint8_depth else spaces.Box(0.0, 1.0, (size, size, 1), np.float32)
    entries: dict[str, spaces.Space] = {"rgb": spaces.Box(0, 255, (size, size, 3), np.uint8), "depth": depth}
    if goal:
        entries[IMAGEGOAL_KEY] = spaces.Box(0, 255, (size, size, 3), np.uint8)
        if goal_depth:
            entries[IMAGEGOAL_DEPTH_KEY] = depth
    return spaces.Dict(entries)


def _batch(space: spaces.Dict, n: int = 3, seed: int = 0) -> dict[str, torch.Tensor]:
    space.seed(seed)
    raw = {k: np.stack([space[k].sample() for _ in range(n)]) for k in space.spaces}
    return preprocess_obs({k: torch.as_tensor(v) for k, v in raw.items()}, space, normalize_images=True)


def test_imagenav_goal_goes_through_the_same_encoder() -> None:
    torch.manual_seed(0)
    encoder = TinyEncoder(dim=6).eval()
    space = _image_space(goal=True)
    extractor = SearchedEncoderExtractor(space, encoder)
    assert extractor.features_dim == 2 * extractor.encoder_dim == 12  # not 12 + 16 * 16 * 3 raw pixels
    assert extractor.encoder is encoder and not extractor.extra_keys
    projected = SearchedEncoderExtractor(space, TinyEncoder(dim=6), features_dim=10)
    assert projected.features_dim == 20

    obs = _batch(space)
    with torch.no_grad():
        out = extractor(obs)
        view = encoder(torch.cat([obs["rgb"].permute(0, 3, 1, 2), obs["depth"].permute(0, 3, 1, 2)], dim=1)).feature
        goal = encoder(torch.cat([obs[IMAGEGOAL_KEY].permute(0, 3, 1, 2),
                                  obs[IMAGEGOAL_DEPTH_KEY].permute(0, 3, 1, 2)], dim=1)).feature
    torch.testing.assert_close(out, torch.cat([view, goal], dim=1))


def test_shared_weights_get_gradients_from_view_and_goal() -> None:
    torch.manual_seed(0)
    encoder = TinyEncoder(dim=6)
    extractor = SearchedEncoderExtractor(_image_space(goal=True), encoder, features_dim=5, freeze=False).train()
    encoder_params = {id(p) for p in encoder.parameters()}
    own = [p for p in extractor.parameters() if id(p) not in encoder_params]
    assert sum(p.numel() for p in own) == sum(p.numel() for p in extractor.projection.parameters())  # one copy only
    obs = _batch(_image_space(goal=True))
    for half in (slice(0, 5), slice(5, 10)):  # the view's embedding, then the goal's
        extractor.zero_grad(set_to_none=True)
        extractor(obs)[:, half].pow(2).sum().backward()
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in encoder.parameters()), half
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in extractor.projection.parameters()), half

    frozen = SearchedEncoderExtractor(_image_space(goal=True), TinyEncoder(dim=6), features_dim=5).train()
    frozen(obs).sum().backward()
    assert all(p.grad is None for p in frozen.encoder.parameters())  # frozen: only the projection learns


def test_a_goal_without_depth_for_an_rgbd_encoder_is_refused() -> None:
    with pytest.raises(ValueError, match=r"no goal sensor for the encoder's 'depth' channel.*goal_depth=True"):
        SearchedEncoderExtractor(_image_space(goal=True, goal_depth=False), TinyEncoder(dim=6))
    space = _image_space(goal=True, goal_depth=False)
    rgb_space = spaces.Dict({k: v for k, v in space.spaces.items() if k != "depth"})
    rgb_only = SearchedEncoderExtractor(rgb_space, TinyEncoder(in_channels=3, dim=6), channels=("rgb",))
    assert rgb_only.goal_keys == (IMAGEGOAL_KEY,) and rgb_only.features_dim == 12


def test_uint8_depth_reads_as_float_depth() -> None:
    """The extractor gives the encoder the same input from the SB3-ready uint8 depth as from float depth."""
    torch.manual_seed(0)
    encoder = TinyEncoder(dim=6).eval()
    float_space, byte_space = _image_space(goal=False), _image_space(goal=False, uint8_depth=True)
    rng = np.random.default_rng(0)
    depth = rng.random((2, SIZE, SIZE, 1), dtype=np.float32)
    rgb = rng.integers(0, 256, (2, SIZE, SIZE, 3), dtype=np.uint8)
    as_bytes = np.rint(depth * 255).astype(np.uint8)
    for normalize in (True, False):
        a = SearchedEncoderExtractor(float_space, encoder, normalize_images=normalize)
        b = SearchedEncoderExtractor(byte_space, encoder, normalize_images=normalize)
        fa = preprocess_obs({"rgb": torch.as_tensor(rgb), "depth": torch.as_tensor(np.rint(depth * 255) / 255)},
                            float_space, normalize_images=normalize)
        fb = preprocess_obs({"rgb": torch.as_tensor(rgb), "depth": torch.as_tensor(as_bytes)}, byte_space,
                            normalize_images=normalize)
        torch.testing.assert_close(a._image(fa, a.channels), b._image(fb, b.channels))


def test_sb3_ppo_on_the_sb3_imagenav_env(episodes: list[Episode]) -> None:
    env = gym.make("autonav/ImageNav-SB3-v0", config=ImageNavConfig(sim=SMALL, goal_depth=True, max_steps=8),
                   split="val", episodes=episodes)
    model = PPO("MultiInputPolicy", env, n_steps=8, batch_size=8, n_epochs=1, seed=0, device="cpu",
                policy_kwargs={"features_extractor_class": SearchedEncoderExtractor,
                               "features_extractor_kwargs": {"encoder": TinyEncoder(dim=6), "features_dim": 8}})
    model.learn(total_timesteps=8)
    extractor = model.policy.features_extractor
    assert extractor.goal_keys == (IMAGEGOAL_KEY, IMAGEGOAL_DEPTH_KEY) and extractor.features_dim == 16
    assert extractor.channels_first[IMAGEGOAL_KEY]  # SB3 transposed the goal picture like the view
    assert sum(p.numel() for p in model.policy.parameters()) < 20_000  # no 12,288-wide raw-pixel input layer
    env.close()
