"""The behavioural-cloning NLL of a recurrent policy over whole demonstrations, from precomputed features.

One definition for every score that asks "how likely are the expert's actions under this policy": the search's
path scores over the supernet (:mod:`autonav.search.path_scores`) and the ranking study's held-out NLL of a
trained agent (:mod:`autonav.studies.ranking`). Each demonstration is walked in order, in truncated-BPTT
chunks of ``lanes`` sequences, with the GRU state carried from chunk to chunk of the same lane, as
:func:`~autonav.search.bc_search.bc_validation_loss` walks images.
"""

from __future__ import annotations

import torch

from autonav.policy.bc import bc_accuracy, bc_loss, gather_batch, plan_chunks
from autonav.policy.demos import DemoSet
from autonav.policy.recurrent import RecurrentPolicy, encode_pointgoal


@torch.no_grad()
def demonstration_nll(policy: RecurrentPolicy, features: DemoSet, chunk_len: int, lanes: int) -> tuple[float, float]:
    """Mean NLL (the BC loss) and accuracy of the expert's labels over every step of ``features``, whose
    observations are the policy's input features ``[L, D]``; the policy is put in eval mode."""
    policy.eval()
    plan = plan_chunks([len(d) for d in features.demos], chunk_len, lanes, rng=None)
    hidden = policy.initial_hidden(lanes)
    total_loss = total_acc = total_steps = 0.0
    for index in range(plan.num_batches):
        batch = gather_batch(features.demos, plan, index)
        t, n = batch.action.shape
        out = policy.forward_sequence(batch.observation.float().reshape(t, n, -1), encode_pointgoal(batch.goal.float()),
                                      batch.prev_action, hidden, batch.masks)
        hidden = out.hidden
        steps = float(batch.valid.sum())
        total_loss += float(bc_loss(out.logits, batch.label, batch.valid)) * steps
        total_acc += float(bc_accuracy(out.logits, batch.label, batch.valid)) * steps
        total_steps += steps
    return total_loss / total_steps, total_acc / total_steps
