"""The recurrent policy decoder, its encoder wrapper, and behavioural-cloning pieces (Stages 2-3)."""

from autonav.policy.agent import (
    POINTGOAL_KEY,
    Agent,
    num_input_channels,
    observations_to_image,
    pointgoal_from_observations,
)
from autonav.policy.bc import (
    ChunkPlan,
    Demonstration,
    SequenceBatch,
    bc_accuracy,
    bc_loss,
    gather_batch,
    inflection_coefficient,
    inflection_weights,
    is_inflection,
    iter_bptt_batches,
    one_hot_labels,
    plan_chunks,
)
from autonav.policy.recurrent import (
    NO_ACTION,
    POINTGOAL_DIM,
    ActResult,
    EvaluateResult,
    PolicyOutput,
    RecurrentPolicy,
    encode_pointgoal,
)

__all__ = [
    "NO_ACTION",
    "POINTGOAL_DIM",
    "POINTGOAL_KEY",
    "ActResult",
    "Agent",
    "ChunkPlan",
    "Demonstration",
    "EvaluateResult",
    "PolicyOutput",
    "RecurrentPolicy",
    "SequenceBatch",
    "bc_accuracy",
    "bc_loss",
    "encode_pointgoal",
    "gather_batch",
    "inflection_coefficient",
    "inflection_weights",
    "is_inflection",
    "iter_bptt_batches",
    "num_input_channels",
    "observations_to_image",
    "one_hot_labels",
    "plan_chunks",
    "pointgoal_from_observations",
]
