"""A finished search against chance: α*'s D_V loss and its rank among uniformly random architectures.

Reloads a search folder's frozen supernet (Stage 1), policy and β (Stage 2) and its demonstrations, and
scores α* and ``num_random`` random paths through the same supernet and policy (single path each), with
SplitNet's path beside them in space S. ``benchmarks/evidence/search_evidence.py`` prints it for finished
folders; :mod:`autonav.bench.repeat_search` runs it after each seed's search.
"""

from __future__ import annotations

from pathlib import Path

import torch
import yaml

from autonav.config import from_dict
from autonav.experiment import ExperimentConfig
from autonav.policy import IN_CHANNELS
from autonav.policy.demos import load_demonstrations, split_demonstrations
from autonav.policy.recurrent import POINTGOAL_DIM, RecurrentPolicy
from autonav.search.bc_search import NUM_ACTIONS, bc_validation_loss, compare_with_random
from autonav.search_space import baseline_architecture, build_supernet, load_architecture
from autonav.utils.checkpoint import load_checkpoint


def evaluate_run(run: Path, num_random: int) -> dict:
    """α*, its D_V loss, rank among ``num_random`` random architectures and softmax(β) of a finished search."""
    config = from_dict(ExperimentConfig, yaml.safe_load((run / "config.yaml").read_text()))
    sim, cfg = config.sim, config.search
    supernet = build_supernet(config.encoder.space, IN_CHANNELS, config.encoder.feature_dim, (sim.height, sim.width))
    supernet.load_state_dict(load_checkpoint(run / "stage1" / "encoder.pt")["model"])
    state = load_checkpoint(run / "stage2" / "checkpoint.pt")
    with torch.no_grad():
        for b, saved in zip(supernet.arch_parameters(), state["beta"]):
            b.copy_(saved)
    policy = RecurrentPolicy(supernet.feature_dim, POINTGOAL_DIM, NUM_ACTIONS, cfg.hidden_size)
    policy.load_state_dict(state["policy"])
    policy.eval()
    _, val = split_demonstrations(load_demonstrations(run / "data" / "demos"), config.demos.val_fraction,
                                  config.demos.split_by_scene, config.seed)
    arch = load_architecture(run / "architecture.json")
    assert tuple(arch.indices) == supernet.derive(), f"{run}: architecture.json does not match the final beta"
    cmp = compare_with_random(supernet, policy, supernet.derive(), val, num_random, config.seed + 1000,
                              cfg.chunk_len, cfg.lanes)
    baseline = None
    if config.encoder.space == "S":  # SplitNet's encoder is a path of S: where does it stand?
        baseline, _ = bc_validation_loss(supernet, policy, baseline_architecture(IN_CHANNELS, 64).indices, val,
                                         cfg.chunk_len, cfg.lanes)
    return {"run": str(run), "seed": config.seed, "arch": arch.to_string(), "ops": list(arch.ops),
            "probs": [p.tolist() for p in supernet.arch_probabilities()], "baseline_val_bc_loss": baseline,
            **cmp.to_dict()}


__all__ = ["evaluate_run"]
