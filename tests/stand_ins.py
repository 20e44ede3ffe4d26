"""Small stand-ins shared by tests: an encoder with the search-space contract, cheap to run."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import torch
import yaml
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


TINY_CONFIG = Path(__file__).resolve().parent / "data" / "tiny.yaml"
"""The tiny experiment as a file: its search sections and a ``retrain:`` section (``tests/test_retrain.py``'s
``TINY``); ``benchmarks/tools/ray_fault.py`` reads the same file."""
TINY_SEARCH: dict = {k: v for k, v in yaml.safe_load(TINY_CONFIG.read_text()).items() if k != "retrain"}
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


def one_line_error(capsys) -> str:  # noqa: ANN001 - pytest's CaptureFixture
    """The CLI's stderr, asserted to be exactly one line and no traceback (the project's bad-input rule)."""
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err
