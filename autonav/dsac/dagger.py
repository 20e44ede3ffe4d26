"""DAgger for the DSAC agent (Ross et al. 2011; seed §5.1), with the seed's symmetry as an option (§5.2).

The stage driver is the project's :func:`autonav.retrain.shared.run_dagger_stage` (rounds, resume, keep rule);
this module holds what is this agent's own. A round ``i``:

1. plays ``dagger.episodes`` episodes, dealt over the fixed targets, each from a random start,
   with the mixture ``beta_i * expert + (1 - beta_i) * learner``: per step the expert's action is executed
   with probability ``beta_i`` (:func:`autonav.retrain.rounds.mixing_rate`), else the learner's;
2. labels every visited pose - the learner's poses, wherever its own actions took it - with the shortest-path
   expert's action distribution (:meth:`autonav.sim.expert.ShortestPathExpert.action_probs`), computed from the
   simulator's true pose, which the expert can do from any free pose;
3. aggregates the labelled samples with every earlier round and the expert's demonstrations (round 0, the
   same rollout with ``beta = 1``);
4. retrains the network (warm-started) on the aggregate: cross-entropy between the expert's distribution and
   the policy, ``L = -sum_a y_a log pi(a | view, target, scene)`` (seed §5.1), optionally on symmetric-swapped
   samples (:mod:`autonav.dsac.symmetry`).

A round's samples are stored once, as what the network reads (the view's RGB uint8 and depth float16; the
goal side is the target's picture, rendered once per run), in ``round_XX/data/samples.pt`` beside the digest
of the collecting network; a resumed round reloads them, and samples another network collected are refused.
Episode ``k`` of round ``i`` depends only on ``(seed, i, k)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from autonav.dsac.config import DSACDaggerConfig
from autonav.dsac.model import SiameseActorCritic, clear_absent_heads, stored_images
from autonav.dsac.rollout import EnvPool, play
from autonav.dsac.symmetry import symmetric_swap
from autonav.dsac.targets import SceneSims, Target, draw_start, episode_to
from autonav.episodes import Episode
from autonav.errors import ConfigError
from autonav.policy.bc import plan_chunks
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint
from autonav.utils.training import TrainingLoop

KIND = "dsac-dagger"
_SALT = 60_013  # keeps DAgger's draws apart from the validation episodes' (same run seed)


@dataclass
class SampleSet:
    """Labelled samples of one round (or an aggregate), one row per visited pose, episodes contiguous."""

    rgb: torch.Tensor  # [S, H, W, 3] uint8, the view
    depth: torch.Tensor  # [S, H, W, 1] float16
    label: torch.Tensor  # [S, 3] the expert's action distribution at the pose
    target: torch.Tensor  # [S] long, index into the run's targets (the goal picture)
    scene: torch.Tensor  # [S] long, the head
    episode: torch.Tensor  # [S] long, episode index within the set
    step: torch.Tensor  # [S] long, step within the episode (0: its start)
    pose: torch.Tensor  # [S, 3] float64, the true pose (x, y, yaw) the label was computed at
    action: torch.Tensor  # [S] long, the action executed there (the expert's or the learner's)
    outcomes: list[dict[str, float]] = field(default_factory=list)
    """Per episode: ``success``, ``steps``, ``spl``, ``expert_share`` (the closed-loop result of the mixture)."""
    env_steps: int = 0
    """Env steps the collection took (the cost the seed's convergence plots count)."""

    def __len__(self) -> int:
        return int(self.label.shape[0])

    def lengths(self) -> list[int]:
        """Steps of each episode, in order."""
        return torch.bincount(self.episode, minlength=len(self.outcomes)).tolist() if len(self) else []

    def state_dict(self) -> dict[str, Any]:
        return {**{k: getattr(self, k) for k in TENSORS}, "outcomes": self.outcomes, "env_steps": self.env_steps}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> SampleSet:
        return cls(**{k: state[k] for k in TENSORS}, outcomes=list(state["outcomes"]),
                   env_steps=int(state["env_steps"]))

    @classmethod
    def empty(cls, height: int, width: int) -> SampleSet:
        """No samples (a DAgger stage without expert demonstrations)."""
        long = [torch.zeros(0, dtype=torch.long) for _ in range(4)]
        return cls(torch.zeros(0, height, width, 3, dtype=torch.uint8),
                   torch.zeros(0, height, width, 1, dtype=torch.float16), torch.zeros(0, 3), *long,
                   torch.zeros(0, 3, dtype=torch.float64), torch.zeros(0, dtype=torch.long))


TENSORS: tuple[str, ...] = ("rgb", "depth", "label", "target", "scene", "episode", "step", "pose", "action")
"""The per-sample fields of a :class:`SampleSet`, in order."""


def concat(sets: Sequence[SampleSet]) -> SampleSet:
    """One set of several, episode indices renumbered so each stays its own episode."""
    kept = [s for s in sets if len(s)] or list(sets[:1])
    offsets = np.cumsum([0] + [len(s.outcomes) for s in kept])
    fields = {name: torch.cat([getattr(s, name) for s in kept]) for name in TENSORS}
    fields["episode"] = torch.cat([s.episode + int(o) for s, o in zip(kept, offsets)])
    return SampleSet(**fields, outcomes=[o for s in kept for o in s.outcomes],
                     env_steps=sum(s.env_steps for s in sets))


def round_episodes(targets: Sequence[Target], count: int, min_distance: float, max_distance: float, seed: int,
                   round_index: int, sims: SceneSims) -> list[Episode]:
    """``count`` episodes of round ``round_index``, dealt over the targets in contiguous blocks (episode ``k``
    goes to target ``k K // count``; every target gets one once ``count >= K``), each from a start drawn with
    ``rng(seed, round, k)``."""
    out = []
    for k in range(count):
        t = k * len(targets) // count
        sim = sims(targets[t].scene_id)
        start = draw_start(sim, targets[t], min_distance, max_distance,
                           np.random.default_rng([seed, _SALT, round_index, k]))
        out.append(episode_to(targets[t], start, f"dagger-r{round_index}-{k}", sim, t))
    return out


def collect(model: SiameseActorCritic, episodes: Sequence[Episode], target_of: Sequence[int], pool: EnvPool,
            beta: float, temperature: float, max_steps: int, seed: int, round_index: int) -> SampleSet:
    """Play ``episodes`` with the mixture and label every visited pose (module docstring, steps 1-2), on the
    run's envs (:func:`autonav.dsac.rollout.play`); ``target_of[k]`` is episode ``k``'s target index."""
    played = play(model, episodes, pool, temperature=temperature, seed=seed * 7 + round_index, beta=beta,
                  labels=True, max_steps=max_steps, rng_seed=(seed, _SALT, round_index))
    outcomes = [{"success": float(r.success), "steps": float(r.steps), "spl": float(r.spl), "expert_share": share}
                for r, share in zip(played.records, played.expert_share)]
    return _as_set(played.rows, outcomes, target_of, [model.scene_index(ep.scene_id) for ep in episodes],
                   played.env_steps)


def _as_set(rows: list[list[tuple[Any, ...]]], outcomes: list[dict[str, float]], target_of: Sequence[int],
            scenes: Sequence[int], env_steps: int) -> SampleSet:
    flat = [(r, k) for k, ep_rows in enumerate(rows) for r in ep_rows]
    if not flat:
        raise ConfigError("dsac.dagger: a round collected no samples")
    return SampleSet(
        rgb=torch.from_numpy(np.stack([r[0] for r, _ in flat])),
        depth=torch.from_numpy(np.stack([r[1] for r, _ in flat]).astype(np.float16)),
        label=torch.from_numpy(np.stack([r[2] for r, _ in flat]).astype(np.float32)),
        target=torch.tensor([target_of[k] for _, k in flat], dtype=torch.long),
        scene=torch.tensor([scenes[k] for _, k in flat], dtype=torch.long),
        episode=torch.tensor([k for _, k in flat], dtype=torch.long),
        step=torch.tensor([r[3] for r, _ in flat], dtype=torch.long),
        pose=torch.tensor([r[4] for r, _ in flat], dtype=torch.float64),
        action=torch.tensor([r[5] for r, _ in flat], dtype=torch.long),
        outcomes=outcomes, env_steps=env_steps)


def save_samples(path: Path, samples: SampleSet, provenance: dict[str, Any]) -> None:
    save_checkpoint(path, {"kind": KIND, "provenance": provenance, **samples.state_dict()})


def load_samples(path: Path, provenance: dict[str, Any]) -> SampleSet | None:
    """The samples at ``path`` if they were collected as ``provenance`` says (None: no file); other
    provenance (another collecting network, other settings) is one ConfigError."""
    if not path.is_file():
        return None
    state = load_checkpoint(path)
    saved = state.get("provenance", {})
    changed = next((k for k in provenance if saved.get(k) != provenance[k]), None)
    if state.get("kind") != KIND or changed is not None:
        raise ConfigError(f"{path}: these DAgger samples were collected with other settings ({changed}: "
                          f"{saved.get(changed)!r} there, {provenance.get(changed)!r} now); use another --out")
    return SampleSet.from_state(state)


def round_outcomes(samples: SampleSet) -> dict[str, float]:
    """Closed-loop means of a round's rollouts (what the driver logs as ``rollouts``)."""
    keys = ("success", "steps", "spl", "expert_share")
    return {k: float(np.mean([o[k] for o in samples.outcomes])) for k in keys} if samples.outcomes else {}


# -- training on the aggregate ---------------------------------------------------------------------------
class DaggerTrainer:
    """Step 4 of the module docstring on :class:`~autonav.utils.training.TrainingLoop` (resumable exactly).

    Feed-forward heads train on ``batch_size`` samples drawn without replacement per epoch; LSTM heads on
    ``(chunk_len, lanes)`` chunks of whole episodes (:func:`autonav.policy.bc.plan_chunks`), the state carried,
    detached, from chunk to chunk of a lane and reset at every episode start. The symmetry swap is drawn per
    sample for feed-forward heads and per episode for LSTM heads (a trajectory keeps one input order). Every
    draw depends on ``(seed, epoch, batch)`` only, so the sampler's position is two integers and the state.
    """

    def __init__(self, model: SiameseActorCritic, data: SampleSet, goals: torch.Tensor, cfg: DSACDaggerConfig,
                 seed: int, folder: Path, progress: bool = False) -> None:
        self.model, self.data, self.goals, self.cfg, self.seed = model, data, goals, cfg, seed
        self.optimizer = torch.optim.Adam(model.trainable_parameters(), lr=cfg.lr)
        self.loop = TrainingLoop(KIND, folder / "checkpoint.pt", cfg.iterations, log_every=cfg.log_every,
                                 checkpoint_every=cfg.checkpoint_every, progress=progress, desc="dagger")
        self.epoch, self.batch = 0, 0
        self.hidden = model.initial_state(cfg.lanes)
        self.lengths = data.lengths()
        self.offsets = np.cumsum([0] + self.lengths)[:-1]
        self._plan: Any = None
        self._plan_epoch = -1

    def run(self) -> dict[str, float]:
        self.loop.resume(self._load)
        self.loop.run(self.step, self._state)
        return {**self.loop.last, "iterations": self.loop.iteration}

    def _state(self) -> dict[str, Any]:
        return {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(), "epoch": self.epoch,
                "batch": self.batch, "hidden": self.hidden.clone()}

    def _load(self, state: dict[str, Any]) -> None:
        from autonav.retrain.agent import check_weights

        check_weights(self.model, state["model"], "dsac network", str(self.loop.path))
        self.optimizer.load_state_dict(state["optimizer"])
        self.epoch, self.batch, self.hidden = int(state["epoch"]), int(state["batch"]), state["hidden"]

    # -- batches -------------------------------------------------------------------------------------
    def _rng(self, *salt: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, _SALT, self.epoch, *salt])

    def _indices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The next batch: sample indices ``[T, N]`` (-1: padding), episode-start masks and swap draws."""
        cfg = self.cfg
        if not self.model.recurrent:
            size = len(self.data)
            per = max(1, min(cfg.batch_size, size))
            if self.batch * per >= size:
                self.epoch, self.batch = self.epoch + 1, 0
            order = self._rng().permutation(size)
            idx = order[self.batch * per:(self.batch + 1) * per][None, :]
            draw = self._rng(self.batch + 1).random(idx.shape) < (cfg.symmetry_p if cfg.symmetry else 0.0)
            return idx, np.ones(idx.shape, dtype=np.float32), draw
        if self._plan_epoch != self.epoch:
            self._plan, self._plan_epoch = plan_chunks(self.lengths, cfg.chunk_len, cfg.lanes, self._rng()), self.epoch
        if self.batch >= self._plan.num_batches:
            self.epoch, self.batch = self.epoch + 1, 0
            self.hidden = torch.zeros_like(self.hidden)
            self._plan, self._plan_epoch = plan_chunks(self.lengths, cfg.chunk_len, cfg.lanes, self._rng()), self.epoch
        ep, st = self._plan.episode[self.batch], self._plan.step[self.batch]
        idx = np.where(ep >= 0, self.offsets[np.maximum(ep, 0)] + np.maximum(st, 0), -1)
        masks = ((ep >= 0) & (st > 0)).astype(np.float32)
        by_episode = self._rng(0).random(len(self.lengths)) < (cfg.symmetry_p if cfg.symmetry else 0.0)
        return idx, masks, np.where(ep >= 0, by_episode[np.maximum(ep, 0)], False)

    def step(self) -> dict[str, float]:
        idx, masks, draw = self._indices()
        self.batch += 1
        data, model = self.data, self.model
        model.train()
        flat = torch.from_numpy(np.maximum(idx, 0)).long()
        valid = torch.from_numpy(idx >= 0)
        view = model.embed(stored_images(data.rgb[flat], data.depth[flat]))
        goal = model.embed(self.goals)[data.target[flat]]
        swap = symmetric_swap(view, goal, data.label[flat], valid.float(), torch.from_numpy(draw), self.cfg.forward)
        fused = model.fuse(swap.view, swap.goal)
        scenes = data.scene[flat]
        hidden = self.hidden if model.recurrent else model.initial_state(0)
        out = model.heads_sequence(fused, scenes, hidden, torch.from_numpy(masks))
        if model.recurrent:
            self.hidden = out.state.detach()
        logp = torch.log_softmax(out.logits, dim=-1)
        per_sample = -(swap.label * logp).sum(-1)
        weight = swap.weight
        loss = (per_sample * weight).sum() / weight.sum().clamp_min(1.0)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.trainable_parameters(), self.cfg.grad_clip)
        clear_absent_heads(model, scenes[valid])
        self.optimizer.step()
        with torch.no_grad():
            hit = swap.label.gather(-1, out.logits.argmax(-1, keepdim=True)).squeeze(-1) > 0
            counted = weight > 0
            accuracy = float(hit[counted].float().mean()) if counted.any() else float("nan")
        swapped = float(swap.swapped[valid].float().mean())
        return {"loss": float(loss.detach()), "accuracy": accuracy, "swapped": swapped}


__all__ = ["DaggerTrainer", "KIND", "SampleSet", "collect", "concat", "load_samples", "round_episodes",
           "round_outcomes", "save_samples"]
