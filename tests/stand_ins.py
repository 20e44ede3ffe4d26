"""Small stand-ins shared by tests: an encoder with the search-space contract, cheap to run."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import torch
from torch import nn


class FakeOutput(NamedTuple):
    feature_map: torch.Tensor
    feature: torch.Tensor


class TinyEncoder(nn.Module):
    """Stands in for a search-space encoder; BatchNorm makes "frozen" also mean "no statistics drift"."""

    def __init__(self, in_channels: int = 4, dim: int = 8) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, dim, 3, stride=2, padding=1)
        self.norm = nn.BatchNorm2d(dim)

    def forward(self, x: torch.Tensor) -> FakeOutput:
        fmap = torch.relu(self.norm(self.conv(x)))
        return FakeOutput(fmap, fmap.mean(dim=(2, 3)))


TINY_SEARCH: dict = {
    "seed": 3,
    "sim": {"width": 32, "height": 32},
    "encoder": {"space": "S", "feature_dim": 32},
    "frames": {"train_scenes": 1, "train_frames": 96, "val_scenes": 1, "val_frames": 32, "workers": 1},
    "auxiliary": {"iterations": 6, "batch_size": 4, "checkpoint_every": 3, "log_every": 3, "eval_frames": 16,
                  "decoder_width": 8, "head_hidden": 16, "progress": False},
    "demos": {"episodes": 6, "scenes": 2, "workers": 1, "max_steps": 60, "bands": ["easy"]},
}
"""An experiment config small enough for a test: 32x32 images, a handful of frames, episodes and steps."""


def save_tiny_agent(path: Path, max_steps: int = 10) -> Path:
    """An untrained 32x32 GRU agent.pt (baseline encoder, feature 16), as `autonav eval` loads it."""
    from autonav.config import to_dict
    from autonav.retrain.agent import TrainedAgent, new_policy, save_agent
    from autonav.experiment import ExperimentConfig
    from autonav.search_space import baseline_architecture, build_encoder
    from autonav.sim.simulator import SimConfig

    config = ExperimentConfig(sim=SimConfig(width=32, height=32))
    config.retrain.max_steps = max_steps
    arch = baseline_architecture(4, 32)
    torch.manual_seed(0)
    agent = TrainedAgent(arch=arch, feature_dim=16, encoder=build_encoder(arch, 16), policy=new_policy(16, 8, seed=0),
                         stage="bc", config=to_dict(config))
    path.parent.mkdir(parents=True, exist_ok=True)
    save_agent(path, agent)
    return path
