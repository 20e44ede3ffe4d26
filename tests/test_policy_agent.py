"""Agent: observation normalisation to the encoder's NCHW input, and encoder + policy wiring."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pytest
import torch
from torch import nn

from autonav.policy import (
    POINTGOAL_DIM,
    Agent,
    RecurrentPolicy,
    encode_pointgoal,
    num_input_channels,
    observations_to_image,
)


class FakeOutput(NamedTuple):
    feature_map: torch.Tensor
    feature: torch.Tensor


class TinyEncoder(nn.Module):
    """Stands in for a search-space encoder: conv -> pooled flat feature, returns (feature_map, feature)."""

    def __init__(self, in_channels: int, dim: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, dim, 3, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> FakeOutput:
        fmap = self.conv(x)
        return FakeOutput(fmap, fmap.mean(dim=(2, 3)))


def make_obs(n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "rgb": rng.integers(0, 256, size=(n, 8, 6, 3), dtype=np.uint8),
        "depth": rng.random(size=(n, 8, 6, 1), dtype=np.float32),
        "pointgoal_with_gps_compass": rng.normal(size=(n, 2)).astype(np.float32),
    }


def test_observations_to_image_normalisation_and_layout() -> None:
    rgb = np.zeros((2, 4, 5, 3), dtype=np.uint8)
    rgb[0, 1, 2] = [255, 0, 51]
    depth = np.full((2, 4, 5, 1), 0.25, dtype=np.float32)
    image = observations_to_image({"rgb": rgb, "depth": depth})
    assert image.shape == (2, 4, 4, 5) and image.dtype == torch.float32
    torch.testing.assert_close(image[0, :3, 1, 2], torch.tensor([1.0, 0.0, 0.2]))
    assert (image[:, 3] == 0.25).all()
    depth_first = observations_to_image({"rgb": rgb, "depth": depth}, channels=("depth", "rgb"))
    assert (depth_first[:, 0] == 0.25).all()
    single = observations_to_image({"rgb": rgb[0], "depth": depth[0]})
    torch.testing.assert_close(single, image[:1])
    assert num_input_channels(("rgb", "depth", "normals")) == 7
    with pytest.raises(ValueError, match="expected"):
        observations_to_image({"rgb": rgb[..., :2], "depth": depth})
    with pytest.raises(KeyError, match="depth"):
        observations_to_image({"rgb": rgb})
    with pytest.raises(ValueError, match="unknown image channel"):
        num_input_channels(("rgbd",))


def test_agent_runs_encoder_then_policy() -> None:
    torch.manual_seed(0)
    encoder = TinyEncoder(4, 10)
    policy = RecurrentPolicy(10, POINTGOAL_DIM, 3, hidden_size=16)
    agent = Agent(encoder, policy)
    obs = make_obs(3, np.random.default_rng(0))
    hidden = policy.initial_hidden(3)
    prev = torch.tensor([0, 1, 2])
    masks = torch.tensor([0.0, 1.0, 1.0])
    out = agent.forward_step(obs, prev, hidden, masks)
    feature = encoder(observations_to_image(obs)).feature
    goal = encode_pointgoal(torch.from_numpy(obs["pointgoal_with_gps_compass"]))
    ref = policy.forward_step(feature, goal, prev, hidden, masks)
    torch.testing.assert_close(out.logits, ref.logits)
    res = agent.act(obs, prev, hidden, masks, deterministic=True)
    assert torch.equal(res.action, ref.logits.argmax(-1))
    assert res.entropy.shape == (3,) and res.entropy.max() <= math.log(3) + 1e-6

    # Frozen encoder: the loss reaches the policy but not the encoder.
    out.logits.sum().backward()
    assert encoder.conv.weight.grad is None
    assert policy.visual_fc[0].weight.grad is not None
    trainable = Agent(encoder, policy, freeze_encoder=False)
    trainable.forward_step(obs, prev, hidden, masks).logits.sum().backward()
    assert encoder.conv.weight.grad is not None


def test_agent_checks_feature_size() -> None:
    agent = Agent(TinyEncoder(4, 10), RecurrentPolicy(12, POINTGOAL_DIM, 3, hidden_size=8))
    with pytest.raises(ValueError, match="encoder feature"):
        agent.act(make_obs(1, np.random.default_rng(1)), torch.zeros(1), torch.zeros(1, 1, 8), torch.zeros(1))
