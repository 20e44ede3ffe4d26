"""A finished search reopened: its frozen supernet, its Stage 2 policy and D_V, to score any path of its space.

The ranking study (:mod:`autonav.studies.ranking`), ``benchmarks/evidence/search_evidence.py`` and a re-derivation of α*
all score paths the way the search itself did (:func:`~autonav.search.bc_search.bc_validation_loss` with the
search's ``feature_source``); this is the one place that rebuilds that state from the folder.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import yaml

from autonav.config import from_dict
from autonav.errors import ConfigError
from autonav.experiment import ExperimentConfig
from autonav.policy.demos import DemoSet, load_demonstrations, split_demonstrations
from autonav.policy.agent import IN_CHANNELS
from autonav.policy.recurrent import POINTGOAL_DIM, RecurrentPolicy
from autonav.search.bc_search import NUM_ACTIONS, bc_validation_loss, policy_input_dim
from autonav.search.derive import first_demos
from autonav.search_space import build_supernet
from autonav.search_space.supernet import Supernet
from autonav.utils.checkpoint import load_checkpoint
from autonav.utils.files import file_digest



@dataclass
class TrainedSearch:
    """What a finished search's D_V score needs; :meth:`loss` scores one path."""

    run: Path
    config: ExperimentConfig
    supernet: Supernet
    policy: RecurrentPolicy
    val: DemoSet
    digest: str
    """Of Stage 1's encoder and Stage 2's checkpoint: which weights a cached score belongs to."""

    def loss(self, arch: tuple[int, ...]) -> float:
        cfg = self.config.search
        return bc_validation_loss(self.supernet, self.policy, arch, self.val, cfg.chunk_len, cfg.lanes,
                                  cfg.feature_source)[0]


def load_trained_search(run: str | Path) -> TrainedSearch:
    """Reopen ``run`` (a finished `autonav search` folder); a missing file is a one-line error."""
    run = Path(run)
    stage1, stage2 = run / "stage1" / "encoder.pt", run / "stage2" / "checkpoint.pt"
    for path in (run / "config.yaml", stage1, stage2, run / "data" / "demos"):
        if not path.exists():
            raise ConfigError(f"{path}: missing; this needs a finished `autonav search` folder")
    config = from_dict(ExperimentConfig, yaml.safe_load((run / "config.yaml").read_text()))
    sim, cfg = config.sim, config.search
    supernet = build_supernet(config.encoder.space, IN_CHANNELS, config.encoder.feature_dim, (sim.height, sim.width),
                              few_shot=config.encoder.few_shot)
    supernet.load_state_dict(load_checkpoint(stage1)["model"])
    supernet.eval()
    state = load_checkpoint(stage2)
    with torch.no_grad():
        for b, saved in zip(supernet.arch_parameters(), state["beta"]):
            b.copy_(saved)
    policy = RecurrentPolicy(policy_input_dim(supernet, cfg.feature_source), POINTGOAL_DIM, NUM_ACTIONS,
                             cfg.hidden_size)
    policy.load_state_dict(state["policy"])
    policy.eval()
    _, val = split_demonstrations(load_demonstrations(run / "data" / "demos"), config.demos.val_fraction,
                                  config.demos.split_by_scene, config.seed)
    return TrainedSearch(run, config, supernet, policy, first_demos(val, cfg.score_demos),
                         f"{file_digest(stage1)}-{file_digest(stage2)}")
