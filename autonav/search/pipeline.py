"""`autonav search` end to end: data, Stage 1, demonstrations, Stage 2, the exported architecture.

Every stage writes files under ``out_dir`` that the next one reads, so each can be inspected, and a
re-run with ``resume=True`` skips what is complete and continues what was interrupted. The stages
(``frames``, ``stage1``, ``stage2`` with the derived architecture) are declared to
:mod:`autonav.utils.staged_run` (:data:`SEARCH`), which checks the folder and writes the summary::

    out_dir/
      config.yaml                  the resolved config the search ran with
      data/frames_train, frames_val   Stage 1 frame shards (index.json + shard_*.npz)
      stage1/                      checkpoint.pt, encoder.pt (supernet ω_f), heads.pt, tb/, eval/
      data/demos                   Stage 2 demonstration shards
      stage2/                      checkpoint.pt, beta_history.json, tb/
      architecture.json            α* (AN-Eq. 14) with β, probabilities, params/MACs/FLOPs, provenance
      beta_history.png             softmax(β) per layer over the search
      search_summary.json          D_V loss of α* and of random architectures, where everything is

**Under torchrun** every rank calls every stage function (:mod:`autonav.utils.staged_run`), so each is safe
to run on every rank and leaves every rank with the same results in memory: the data stores are collected
by rank 0 first (:func:`~autonav.utils.distributed.main_first`; the collectors reuse a complete store, so the
other ranks then just open it), Stage 1 and Stage 2 are data-parallel (their own module docstrings), only
rank 0 opens a TensorBoard writer, and the checks and files after the search (the D_V comparison with random
architectures, ``architecture.json``, ``beta_history.png``) are made by rank 0 and handed to every rank
(:func:`~autonav.utils.distributed.on_main`), so the rank that writes the file is the one whose numbers all
ranks report.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torch.utils.tensorboard import SummaryWriter

from autonav.auxiliary.collect import collect_frames
from autonav.auxiliary.trainer import train_auxiliary
from autonav.config import to_dict
from autonav.errors import ConfigError
from autonav.experiment import ExperimentConfig, config_difference
from autonav.policy.demos import collect_demonstrations, load_demonstrations, split_demonstrations
from autonav.search.bc_search import BCSearch, RandomComparison, SearchResult, bc_validation_loss, compare_with_random
from autonav.policy.agent import IN_CHANNELS  # RGB-D, the seed's input
from autonav.search.config import BCSearchConfig
from autonav.search.derive import PathScorer, evolve, exhaustive, first_demos
from autonav.search.path_scores import score_every_path
from autonav.policy.demos import DemoSet
from autonav.search_space.supernet import Supernet
from autonav.utils.files import file_digest
from autonav.search.plots import plot_beta_history
from autonav.search_space import build_supernet, save_architecture
from autonav.utils.checkpoint import load_checkpoint
from autonav.utils.distributed import check_divisible, context, is_main, main_first, on_main
from autonav.utils.staged_run import Need, RunKind, Stage, StagedRun



@dataclass
class SearchOutcome:
    """Where the search put its results, and the headline numbers."""

    out_dir: Path
    architecture_path: Path
    arch_string: str
    params: int
    macs: int
    probabilities: list[list[float]]
    candidates: list[list[str]]
    comparison: RandomComparison
    derive: dict[str, Any] = dataclasses.field(default_factory=dict)
    """How α* was chosen (``search.derive``), as ``architecture.json``'s provenance records it."""


def search_config_difference(saved: object, config: ExperimentConfig) -> tuple[str, object, object] | None:
    """:func:`config_difference` over what a search uses: the ``retrain:`` section is left out, so resizing
    the retrain of a named search does not make its finished search folders unresumable."""
    if isinstance(saved, dict):
        saved = {k: v for k, v in saved.items() if k != "retrain"}
    return config_difference(saved, dataclasses.replace(config, retrain=type(config.retrain)()))


SEARCH = RunKind("search", noun="search", owner="the search in this folder", difference=search_config_difference,
                 summary="search_summary.json", stage_entries=False, reopen_needs_resume=True, rewrite_config=True,
                 skip_done=False, isolate_stages=False)
"""`autonav search`'s folders: an existing one needs ``--resume``, and then every stage is re-entered, resuming
from its own files (data stores, checkpoints) and handing its results on in memory; the config is rewritten
(its ``retrain:`` section may change); the global RNG is seeded once, before the first stage."""


class _Search:
    """The stages of one search (module docstring), passing their results on as attributes."""

    def __init__(self, config: ExperimentConfig, out: Path, progress: bool) -> None:
        self.config, self.out, self.progress = config, out, progress
        self.summary: dict[str, Any] = {}

    def staged_run(self) -> StagedRun:
        stages = [
            Stage("frames", self.stage_frames, done="data/frames_val/index.json",
                  started=("data/frames_train/index.json",)),
            Stage("stage1", self.stage_stage1, done="stage1/encoder.pt", started=("stage1/checkpoint.pt",),
                  needs=(Need("frames"),)),
            Stage("stage2", self.stage_stage2, done="architecture.json",
                  started=("data/demos/index.json", "stage2/checkpoint.pt"), needs=(Need("stage1"),)),
        ]
        return StagedRun(self.out, SEARCH, self.config, self.config.seed, stages)

    def stage_frames(self) -> None:
        """Data for Stage 1: expert and random-walk frames from train scenes, held-out frames from val scenes."""
        config, out, progress = self.config, self.out, self.progress
        sim, seed, frames = config.sim, config.seed, config.frames
        image_size = (sim.height, sim.width)
        progress = progress and is_main()
        # rank 0 collects, the other ranks then open the complete stores (collect_frames reuses them)
        self.train_frames = main_first(lambda: collect_frames(
            out / "data" / "frames_train", "train", frames.train_scenes, frames.train_frames, image_size,
            frames.workers, seed, sim_config=sim, progress=progress))
        self.val_frames = main_first(lambda: collect_frames(
            out / "data" / "frames_val", "val", frames.val_scenes, frames.val_frames, image_size, frames.workers,
            seed + 1, sim_config=sim, progress=progress))

    def stage_stage1(self) -> None:
        """Stage 1 (AN-Eq. 10): the supernet's shared weights on the auxiliary tasks, one uniform path per step."""
        config = self.config
        image_size = (config.sim.height, config.sim.width)
        self.supernet = build_supernet(config.encoder.space, IN_CHANNELS, config.encoder.feature_dim, image_size,
                                       few_shot=config.encoder.few_shot)
        aux_config = dataclasses.replace(config.auxiliary, progress=config.auxiliary.progress and self.progress)
        self.stage1 = train_auxiliary(self.supernet, aux_config, self.train_frames, self.out / "stage1", resume=True,
                                      eval_data=self.val_frames)

    def stage_stage2(self) -> None:
        """Demonstrations, Stage 2 and the derived architecture α* (AN-Eq. 14)."""
        config, out, progress, supernet, stage1 = self.config, self.out, self.progress, self.supernet, self.stage1
        sim, seed = config.sim, config.seed
        main = is_main()
        # Demonstrations, split into D_T (policy) and D_V (architecture), Algorithm 1; rank 0 collects first,
        # the other ranks reuse the complete store, and every rank splits it alike (seeded).
        demo_cfg = config.demos
        demo_path = main_first(lambda: collect_demonstrations(
            out / "data" / "demos", num_episodes=demo_cfg.episodes, num_scenes=demo_cfg.scenes, sim=sim, seed=seed,
            bands=demo_cfg.bands, action_noise=demo_cfg.action_noise, max_steps=demo_cfg.max_steps,
            workers=demo_cfg.workers, progress=progress and main,
        ))
        train_demos, val_demos = split_demonstrations(load_demonstrations(demo_path), demo_cfg.val_fraction,
                                                      demo_cfg.split_by_scene, seed)

        # Stage 2: alternate β (two paths, D_V) and ω_π (one uniform path, D_T) with ω_f frozen.
        encoder_state = load_checkpoint(stage1.encoder_path)["model"]
        supernet.load_state_dict(encoder_state)
        writer = SummaryWriter(str(out / "stage2" / "tb")) if main else None
        search = BCSearch(supernet, train_demos, val_demos, config.search, seed, out / "stage2", writer, progress)
        result = search.run(resume=True)
        if writer is not None:
            writer.close()

        # α*: β's argmax (AN-Eq. 14), or the path of lowest D_V loss (search.derive), found by rank 0.
        cfg = config.search
        scoring = first_demos(val_demos, cfg.score_demos)
        derived, derivation = on_main(lambda: derive_architecture(supernet, result, scoring, cfg, seed,
                                                                  out / "stage2" / "path_scores.json"))
        # Evidence that the search beats chance: D_V loss of α* against uniformly random architectures,
        # evaluated by rank 0, whose numbers every rank then reports.
        comparison = on_main(lambda: compare_with_random(supernet, result.policy, derived, scoring,
                                                         cfg.eval_random_archs, seed + 100, cfg.chunk_len, cfg.lanes,
                                                         cfg.feature_source))

        provenance: dict[str, Any] = {"config": to_dict(config), "seed": seed,
                                      "stage1_iterations": stage1.iterations, "stage2_iterations": search.iteration,
                                      "derive": derivation}
        arch = supernet.architecture(derived, provenance=provenance)
        arch_path = out / "architecture.json"
        candidates = [list(supernet.space.candidates(i)) for i in range(supernet.space.num_layers)]

        def export() -> dict[str, Any]:
            """architecture.json and the β plot, written once; the record (params, MACs) goes to every rank."""
            record = save_architecture(arch, arch_path, feature_dim=config.encoder.feature_dim)
            plot_beta_history(result.history, candidates, out / "beta_history.png")
            return record

        record = on_main(export)
        summary = {
            "architecture": str(arch_path), "arch_string": arch.to_string(), "arch": list(derived),
            "derive": derivation,
            "probabilities": result.probabilities,
            "against_random": comparison.to_dict(),
            "stage1_losses": stage1.losses,
            "files": {"stage1": str(out / "stage1"), "stage2": str(out / "stage2"),
                      "beta_history": str(out / "beta_history.png"), "tensorboard": [str(out / "stage1" / "tb"),
                                                                                     str(out / "stage2" / "tb")]},
        }
        self.summary = summary
        self.outcome = SearchOutcome(
            out_dir=out, architecture_path=arch_path, arch_string=arch.to_string(),
            params=int(record["params"]), macs=int(record["macs"]),
            probabilities=result.probabilities,
            candidates=candidates,
            comparison=comparison,
            derive=derivation,
        )


def derive_architecture(supernet: Supernet, result: SearchResult, demos: DemoSet, cfg: BCSearchConfig, seed: int,
                        scores_path: Path) -> tuple[tuple[int, ...], dict[str, Any]]:
    """α* by ``cfg.derive`` (:class:`~autonav.search.config.BCSearchConfig`) and how it was found."""
    if cfg.derive == "beta":
        return tuple(result.arch), {"rule": "beta", "note": "argmax of beta per layer (AN-Eq. 14)"}
    key = {"policy": file_digest(scores_path.parent / "checkpoint.pt"), "demos": len(demos.demos),
           "feature_source": cfg.feature_source}
    scorer = PathScorer(lambda a: bc_validation_loss(supernet, result.policy, a, demos, cfg.chunk_len, cfg.lanes,
                                                     cfg.feature_source)[0], scores_path, key,
                        score_all=lambda skip, record: score_every_path(
                            supernet, result.policy, demos, cfg.chunk_len, cfg.lanes, cfg.feature_source,
                            skip=skip, on_score=record))
    if cfg.derive == "exhaustive":
        best, loss = exhaustive(scorer, supernet.space.name)
    else:
        best, loss = evolve(scorer, supernet.space.name, cfg.evolution_population, cfg.evolution_generations, seed)
    return best, {"rule": cfg.derive, "scored": len(scorer.scores), "val_bc_loss": loss,
                  "scoring_demos": len(demos.demos), "scores": str(scores_path)}


def run_search(config: ExperimentConfig, out_dir: str | Path, resume: bool = False,
               progress: bool = True) -> SearchOutcome:
    """Run (or continue) a whole search and return where its results are."""
    world = context().world_size  # under torchrun the batches must split over the ranks: refused before any work
    check_divisible("auxiliary.batch_size", config.auxiliary.batch_size, world)
    check_divisible("search.lanes", config.search.lanes, world)
    if config.encoder.few_shot and config.search.derive == "beta":
        raise ConfigError("encoder.few_shot: a few-shot supernet has no two-path β update (its split layer runs one "
                          "candidate); set search.derive: exhaustive or evolution")
    search = _Search(config, Path(out_dir), progress)
    search.staged_run().run(resume=resume, closing=lambda result: search.summary)
    return search.outcome
