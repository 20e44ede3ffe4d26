"""One training loop for the five trainers: iterate, log, validate, checkpoint, resume (redesign issue 13).

Stage 1's auxiliary pretraining, the search's BC loop, the retrain's BC, the localisation pretraining and
the topological imitation all run this loop around their own update; read top to bottom::

    loop.resume(load)                      # optional: continue from checkpoint.pt (kind-checked)
    while loop.iteration < total:
        values = step()                    # the trainer's update; its scalars, e.g. {"loss": .., "accuracy": ..}
        loop.iteration += 1
        log       every log_every iterations and after the last one
        validate  every validate_every iterations (0: never mid-run) and at the end of the run
        save      every checkpoint_every iterations and after the last one
        callback(iteration, values)        # may raise to stop the run; the last checkpoint stays valid

A trainer supplies its ``step``, its ``validate`` and its ``state`` / ``load`` (model, optimiser, stream
position, RNGs); :class:`TrainingLoop` carries the rest from iteration to iteration and writes it into the
same checkpoint, so a killed run resumes to exactly the weights, logs and validations of an uninterrupted one:

* **Log window.** The values of the last ``log_every`` iterations. Every ``log_every`` iterations, and
  after the last one, their means (a name over the iterations that reported it) become one
  :attr:`~TrainingLoop.history` entry (``{"iteration": i, **means}``) and TensorBoard scalars
  ``<prefix>/<name>`` (a writer passed in). The last line of a run whose length is not a multiple of
  ``log_every`` therefore overlaps the line before it.
* **Validation rule** (the one rule of all five trainers): with a ``validate`` function, after every
  ``validate_every``-th iteration and always at the end of the run, once: after the last iteration, or,
  for a run resumed at its end whose latest validation is not at that iteration, right away. Its summary
  becomes one :attr:`~TrainingLoop.validations` entry and ``val/<name>`` scalars.
* **Checkpoints** are atomic (:func:`autonav.utils.checkpoint.save_checkpoint`, loaded with
  ``weights_only=True``) and record their ``kind``: resuming a checkpoint of another kind is a one-line
  :class:`~autonav.errors.CheckpointError`, as is one written before checkpoints recorded a kind.

:class:`TruncatedBPTTConfig` holds the settings the three truncated-BPTT trainers share (the retrain's
``bc:``, the topological ``il:`` and the ``search:`` section), under the YAML keys they always had.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from autonav.config import bounded, check_bounds
from autonav.errors import CheckpointError, TrainingError
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint

Step = Callable[[], Mapping[str, float]]
"""One update; returns its scalars by name (a name may be missing from some iterations)."""
Validate = Callable[[int], Mapping[str, float]]
"""``validate(iteration) -> summary``; a trainer that records its own results returns ``{}``."""
StepCallback = Callable[[int, Mapping[str, float]], None]
"""``callback(iteration, values)`` after every iteration; it may raise to stop the run."""


class ScalarWriter(Protocol):
    """The part of ``torch.utils.tensorboard.SummaryWriter`` the loop uses."""

    def add_scalar(self, tag: str, scalar_value: float, global_step: int) -> Any: ...


@dataclass
class TruncatedBPTTConfig:
    """A truncated-BPTT run on demonstrations: its length and cadence (what :class:`TrainingLoop` takes)
    and its ``(chunk_len, lanes)`` batches. The retrain's BC, the topological imitation and the search's
    BC loop extend it with their own optimiser settings."""

    iterations: int = bounded(400, ge=1)
    """Updates in total, one ``(chunk_len, lanes)`` batch each; a resumed run continues up to this count."""
    chunk_len: int = bounded(16, ge=1)
    """T: steps per truncated-BPTT chunk; the recurrent state is carried, detached, from chunk to chunk."""
    lanes: int = bounded(8, ge=1)
    """N: sequences side by side in a batch."""
    grad_clip: float = bounded(1.0, gt=0.0)
    """Max gradient norm of a policy update."""
    checkpoint_every: int = bounded(100, ge=1)
    """Write ``checkpoint.pt`` every this many updates (and after the last)."""
    log_every: int = bounded(10, ge=1)
    """Log window: mean loss and accuracy (TensorBoard) every this many updates (and after the last)."""

    def __post_init__(self) -> None:
        check_bounds(self)


class TrainingLoop:
    """The loop of the module docstring: a trainer's iteration count, log window, history, validations,
    and its checkpoint at ``path`` (kind ``kind``); :meth:`run` drives the trainer's hooks."""

    def __init__(self, kind: str, path: str | Path, total: int, *, log_every: int, checkpoint_every: int,
                 validate_every: int = 0, writer: ScalarWriter | None = None, prefix: str = "train",
                 progress: bool = True, desc: str = "train", main: bool = True) -> None:
        if total < 1 or log_every < 1 or checkpoint_every < 1 or validate_every < 0:
            raise ValueError(f"TrainingLoop: total {total}, log_every {log_every} and checkpoint_every "
                             f"{checkpoint_every} must be >= 1, validate_every {validate_every} >= 0")
        self.kind, self.path, self.total = kind, Path(path), total
        self.log_every, self.checkpoint_every, self.validate_every = log_every, checkpoint_every, validate_every
        self.writer, self.prefix, self.progress, self.desc = writer, prefix, progress, desc
        self.main = main
        """False on the non-zero ranks of a data-parallel run (:mod:`autonav.utils.distributed`): they keep the
        same iteration, history and validations but write no checkpoint, no TensorBoard and no progress bar,
        so rank 0 is the only writer; every rank resumes by reading the same checkpoint."""
        self.iteration = 0
        self.window: list[dict[str, float]] = []
        """Values of the last ``log_every`` iterations, oldest first."""
        self.history: list[dict[str, float]] = []
        """One entry per log line: ``iteration`` and the window means."""
        self.validations: list[dict[str, Any]] = []
        """One entry per validation: ``iteration`` and the summary."""

    @property
    def last(self) -> dict[str, float]:
        """The latest log line's means (empty before the first)."""
        return {k: v for k, v in self.history[-1].items() if k != "iteration"} if self.history else {}

    # -- checkpoints -----------------------------------------------------------------------------------
    def save(self, state: Callable[[], dict[str, Any]]) -> None:
        """Write the trainer's ``state()`` and the loop's own into one atomic checkpoint (rank 0 only)."""
        if not self.main:
            return
        save_checkpoint(self.path, {**state(), "kind": self.kind, "iteration": self.iteration,
                                    "window": self.window, "history": self.history,
                                    "validations": self.validations})

    def resume(self, load: Callable[[dict[str, Any]], None]) -> bool:
        """Continue from the checkpoint if there is one (False: none, nothing changed): check its kind, hand
        it to the trainer's ``load`` (which checks and restores the trainer's state), restore the loop's."""
        if not self.path.is_file():
            return False
        state = load_checkpoint(self.path)
        if state.get("kind") != self.kind:
            found = ("no kind (written before checkpoints recorded one)" if state.get("kind") is None
                     else f"kind {state.get('kind')!r}")
            raise CheckpointError(f"{self.path}: checkpoint has {found}, this run resumes only {self.kind!r} "
                                  "(use another out folder)")
        load(state)
        self.iteration = int(state["iteration"])
        self.window = [dict(values) for values in state.get("window", []) if isinstance(values, dict)]
        self.history = list(state.get("history", []))
        self.validations = list(state.get("validations", []))
        return True

    # -- the loop --------------------------------------------------------------------------------------
    def run(self, step: Step, state: Callable[[], dict[str, Any]], validate: Validate | None = None,
            callback: StepCallback | None = None) -> None:
        """Iterate from :attr:`iteration` up to ``total`` (module docstring)."""
        bar = tqdm(total=self.total, initial=min(self.iteration, self.total), desc=self.desc, unit="it",
                   disable=not (self.progress and self.main), dynamic_ncols=True, leave=False)
        try:
            while self.iteration < self.total:
                values = step()
                self._check_finite(values)
                self.iteration += 1
                self.window = [*self.window, {k: float(v) for k, v in values.items()}][-self.log_every:]
                last = self.iteration == self.total
                if last or self.iteration % self.log_every == 0:
                    self._log()
                    bar.set_postfix({k: f"{v:.3f}" for k, v in self.last.items()})
                if validate is not None and (last or (self.validate_every and
                                                      self.iteration % self.validate_every == 0)):
                    self._validate(validate)
                if last or self.iteration % self.checkpoint_every == 0:
                    self.save(state)
                bar.update(1)
                if callback is not None:
                    callback(self.iteration, values)
            if validate is not None and not (self.validations and self.validations[-1]["iteration"] == self.iteration):
                self._validate(validate)  # resumed at its end, but its last iteration was never validated
                self.save(state)
        finally:
            bar.close()

    def _check_finite(self, values: Mapping[str, float]) -> None:
        """Stop the run at a NaN or infinite loss, before it is counted, logged or saved.

        Why: a diverged run used to go on to its end and write NaN weights that the next stage loaded as if
        trained (Stage 1 "completed" with an all-NaN ``encoder.pt``). Raising here leaves the stage unfinished
        and its last checkpoint (finite weights) in place.
        """
        for name, value in values.items():
            if "loss" in name and not math.isfinite(float(value)):
                raise TrainingError(
                    f"{self.path.parent}: {self.desc}: {name} is {float(value)} at iteration {self.iteration + 1}, "
                    "training diverged and the stage is not marked done; lower its learning rate and start "
                    "again in a fresh --out")

    def _log(self) -> None:
        names = dict.fromkeys(name for values in self.window for name in values)
        means = {name: float(np.mean([v[name] for v in self.window if name in v])) for name in names}
        self.history.append({"iteration": self.iteration, **means})
        if self.writer is not None and self.main:
            for name, value in means.items():
                self.writer.add_scalar(f"{self.prefix}/{name}", value, self.iteration)

    def _validate(self, validate: Validate) -> None:
        summary = dict(validate(self.iteration))
        self.validations.append({"iteration": self.iteration, **summary})
        if self.writer is not None and self.main:
            for name, value in summary.items():
                self.writer.add_scalar(f"val/{name}", value, self.iteration)


__all__ = ["ScalarWriter", "Step", "StepCallback", "TrainingLoop", "TruncatedBPTTConfig", "Validate"]
