"""A seeded, resumable walk over a demonstration split in truncated-BPTT chunks (Stages 2-3).

:class:`ChunkStream` lays the episodes of a :class:`~autonav.policy.demos.DemoSet` into lanes with
:func:`autonav.policy.bc.plan_chunks`, one plan per epoch, and carries the detached GRU state from chunk to
chunk of the same lanes. The search's two splits (:mod:`autonav.search.bc_search`) and the retrain's BC
stage (:mod:`autonav.retrain.bc`) walk their demonstrations with it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from autonav.policy.bc import SequenceBatch, gather_batch, plan_chunks

if TYPE_CHECKING:
    from autonav.policy.demos import DemoSet


class ChunkStream:
    """Endless, seeded walk over one demonstration split in (T, N) chunks, with its carried GRU state.

    Epoch ``e`` lays the episodes into lanes with ``rng = default_rng([seed, salt, e])``; the position is
    ``(epoch, batch)``, so the stream's state is two integers and a hidden tensor.
    """

    def __init__(self, demos: DemoSet, chunk_len: int, lanes: int, hidden_size: int, seed: int, salt: int) -> None:
        self.demos = demos.demos
        self.chunk_len, self.lanes, self.seed, self.salt = chunk_len, lanes, seed, salt
        self.epoch, self.batch = 0, 0
        self.hidden = torch.zeros(1, lanes, hidden_size)
        self._plan_epoch = -1
        self._plan = None

    def _current_plan(self):  # noqa: ANN202 - ChunkPlan
        if self._plan_epoch != self.epoch:
            rng = np.random.default_rng([self.seed, self.salt, self.epoch])
            self._plan = plan_chunks([len(d) for d in self.demos], self.chunk_len, self.lanes, rng)
            self._plan_epoch = self.epoch
        return self._plan

    def next(self) -> tuple[SequenceBatch, Tensor]:
        """The next batch and the GRU state to start it from."""
        plan = self._current_plan()
        if self.batch >= plan.num_batches:
            self.epoch, self.batch = self.epoch + 1, 0
            self.hidden = torch.zeros_like(self.hidden)
            plan = self._current_plan()
        batch = gather_batch(self.demos, plan, self.batch)
        self.batch += 1
        return batch, self.hidden

    def state_dict(self) -> dict[str, Any]:
        return {"epoch": self.epoch, "batch": self.batch, "hidden": self.hidden.clone()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.epoch, self.batch = int(state["epoch"]), int(state["batch"])
        self.hidden = state["hidden"].clone()


__all__ = ["ChunkStream"]
