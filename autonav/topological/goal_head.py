"""The goal-reached head: "am I within the success radius (geodesic) of the goal?" from the view and the goal
picture, and the STOP rule that uses it (issue 29, item 2, first bullet).

Why a separate head: newer ImageNav work places the usual bottleneck in last-mile goal matching and the STOP
decision, and with our small imitation budget the policy's STOP logit is trained on one label per goal
segment (the expert's single STOP step). The head instead gets a dense binary label at *every*
demonstration step, computed from the simulator's geodesic distance (:func:`goal_labels`), and reads the
siamese comparison of the current view with the goal through the same frozen encoders:

``x = [s_t * s_g, |s_t - s_g|, e_t * e_g, |e_t - e_g|, F_Loc(e_t, e_g)]``

with ``s = F_vis(o)`` (both the view and the goal through the one F_vis) and ``e = F_CNN(o)``, F_Loc's logit of
TM-Eq. 1 (the localisation / goal-similarity signal); the memory-less agent has no F_CNN and uses the
``s`` terms alone. The element-wise product and absolute difference make the input symmetric in view and
goal, as the localisation head is. ``p = sigmoid(MLP(x))``.

STOP rule (``topological.stop``): ``policy`` keeps the policy's own STOP; ``goal_head`` calls STOP exactly
when ``p > topological.goal_head.threshold`` and otherwise takes the policy's best *motion* action
(:func:`choose_action`). The head is trained in the imitation stage, before the policy, on the same encoded
demonstrations (:func:`train_goal_head`); it does not change the policy's training.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from autonav.config import ConfigValueError, bounded, check_bounds
from autonav.errors import ConfigError
from autonav.sim.agent import Action

STOP_RULES: tuple[str, ...] = ("policy", "goal_head")


@dataclass
class GoalHeadConfig:
    """The goal-reached head's size, training and threshold; the ``topological.goal_head`` YAML section."""

    threshold: float = bounded(0.5, gt=0.0, lt=1.0)
    """STOP when the head's probability exceeds this (``topological.stop: goal_head``)."""
    hidden_dim: int = bounded(64, ge=1, integer=True)
    iterations: int = bounded(400, ge=0, integer=True)
    """Adam updates on the demonstration steps (0: no head is trained)."""
    batch_size: int = bounded(256, ge=1, integer=True)
    lr: float = bounded(1e-3, gt=0.0)
    weight_decay: float = bounded(1e-4, ge=0.0)

    def __post_init__(self) -> None:
        check_bounds(self)


def check_stop_rule(rule: str) -> str:
    """``topological.stop`` checked: one of :data:`STOP_RULES`."""
    if rule not in STOP_RULES:
        raise ConfigValueError("stop", f"expected one of {list(STOP_RULES)}, got {rule!r}")
    return rule


def goal_labels(geodesic: np.ndarray | Tensor | Sequence[float], radius: float) -> Tensor:
    """The head's targets: 1 where the geodesic distance to the goal is below ``radius`` (strict, as ImageNav's
    success test), else 0; ``[T]`` float32."""
    d = torch.as_tensor(np.asarray(geodesic, dtype=np.float64))
    return (d < float(radius)).to(torch.float32)


class GoalHead(nn.Module):
    """``p(within radius | view, goal)`` from the siamese comparison of their features (module docstring).

    Args:
        feature_dim: ``D`` of F_vis.
        embed_dim: ``d`` of F_CNN (0: the memory-less agent, ``s`` terms only).
        hidden_dim: width of the MLP's hidden layer.
    """

    def __init__(self, feature_dim: int, embed_dim: int, hidden_dim: int = 64) -> None:
        super().__init__()
        self.feature_dim, self.embed_dim, self.hidden_dim = int(feature_dim), int(embed_dim), int(hidden_dim)
        width = 2 * self.feature_dim + (2 * self.embed_dim + 1 if self.embed_dim else 0)
        self.mlp = nn.Sequential(nn.Linear(width, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, 1))

    def forward(self, s_t: Tensor, s_goal: Tensor, e_t: Tensor | None = None, e_goal: Tensor | None = None,
                loc_logit: Tensor | None = None) -> Tensor:
        """Logits ``[N]`` (``e_*`` and ``loc_logit`` only when ``embed_dim > 0``)."""
        parts = [s_t * s_goal, (s_t - s_goal).abs()]
        if self.embed_dim:
            if e_t is None or e_goal is None or loc_logit is None:
                raise ValueError("GoalHead: this head reads the localisation embeddings; pass e_t, e_goal, loc_logit")
            parts += [e_t * e_goal, (e_t - e_goal).abs(), loc_logit.reshape(-1, 1)]
        return self.mlp(torch.cat(parts, dim=-1)).squeeze(-1)


def head_inputs(agent: Any, s_t: Tensor, s_goal: Tensor, e_t: Tensor | None,
                e_goal: Tensor | None) -> tuple[Tensor, Tensor, Tensor | None, Tensor | None, Tensor | None]:
    """The head's arguments from an agent's features: F_Loc's logit added where the agent has F_Loc."""
    loc = agent.localization
    if loc is None or e_t is None or e_goal is None or e_t.shape[-1] == 0:
        return s_t, s_goal, None, None, None
    return s_t, s_goal, e_t, e_goal, loc.pair_logits(e_t, e_goal)


def goal_probability(agent: Any, s_t: Tensor, s_goal: Tensor, e_t: Tensor | None,
                     e_goal: Tensor | None) -> Tensor | None:
    """``p [N]`` of the agent's goal head (None when it has none)."""
    head = getattr(agent, "goal_head", None)
    if head is None:
        return None
    with torch.no_grad():
        return torch.sigmoid(head(*head_inputs(agent, s_t, s_goal, e_t, e_goal)))


def goal_similarity(agent: Any) -> float | None:
    """F_Loc's closeness probability (TM-Eq. 1) of env 0's last view and its goal picture: the goal-view
    similarity the agent computes with its own localisation network (None without one)."""
    loc, e_t = agent.localization, agent.last_embedding
    _, e_goal = agent.goal_codes()
    if loc is None or e_t is None or e_goal is None or e_t.shape[-1] == 0:
        return None
    with torch.no_grad():
        return float(loc.similarity(e_goal[:1].unsqueeze(1), e_t[:1])[0, 0])


def act_with_stop_rule(agent: Any, features: Tensor, context: Tensor, prev_action: Tensor, hidden: Tensor,
                       masks: Tensor, deterministic: bool,
                       generator: torch.Generator | None = None) -> tuple[Any, Tensor | None]:
    """One step's action under the agent's STOP rule, and the goal head's ``p`` (None without a head).

    ``policy``: the policy's own :meth:`act`; ``goal_head``: its logits with :func:`choose_action`. The
    returned object has ``.action`` and ``.hidden`` either way."""
    s_goal, e_goal = agent.goal_codes()
    p_goal = None
    if agent.goal_head is not None and s_goal is not None:
        p_goal = goal_probability(agent, features, s_goal, agent.last_embedding, e_goal)
    if agent.stop_rule == "goal_head":
        if p_goal is None:
            raise ConfigError("topological.stop: goal_head needs a trained goal-reached head; this agent has none")
        out = agent.policy.forward_step(features, context, prev_action, hidden, masks)
        action = choose_action(out.logits, p_goal, agent.stop_threshold, deterministic, generator)
        return SimpleNamespace(action=action, hidden=out.hidden), p_goal
    return agent.policy.act(features, context, prev_action, hidden, masks, deterministic=deterministic,
                            generator=generator), p_goal


def choose_action(logits: Tensor, p_goal: Tensor, threshold: float, deterministic: bool,
                  generator: torch.Generator | None = None) -> Tensor:
    """The ``goal_head`` STOP rule for ``[N, A]`` logits: STOP where ``p_goal > threshold``, else the policy's
    best (or sampled) motion action, STOP masked out."""
    stop = int(Action.STOP)
    motion = logits.clone()
    motion[:, stop] = -torch.inf
    if deterministic:
        action = motion.argmax(dim=-1)
    else:
        action = torch.multinomial(torch.softmax(motion, dim=-1), 1, generator=generator).squeeze(-1)
    return torch.where(p_goal.to(action.device) > threshold, torch.full_like(action, stop), action)


def demo_training_set(agent: Any, demos: Sequence[Any], geodesics: Sequence[np.ndarray],
                      radius: float) -> tuple[tuple[Tensor, ...], Tensor]:
    """The head's inputs and labels over every step of the encoded demonstrations (:class:`EncodedDemo`):
    step ``t`` pairs the view with the goal searched at ``t``; the label is ``geodesic[t] < radius``."""
    if len(demos) != len(geodesics):
        raise ValueError(f"demo_training_set: {len(demos)} demonstrations but {len(geodesics)} geodesic arrays")
    s_t, s_g, e_t, e_g, labels = [], [], [], [], []
    for demo, geo in zip(demos, geodesics):
        if len(geo) != len(demo):
            raise ValueError(f"demo_training_set: {len(demo)} steps but {len(geo)} geodesic distances")
        idx = demo.goal_index.long()
        s_t.append(demo.features)
        s_g.append(demo.goal_features[idx])
        e_t.append(demo.embeddings)
        e_g.append(demo.goal_embeddings[idx])
        labels.append(goal_labels(geo, radius))
    with torch.no_grad():
        inputs = head_inputs(agent, torch.cat(s_t), torch.cat(s_g), torch.cat(e_t), torch.cat(e_g))
    return tuple(x.detach() if x is not None else None for x in inputs), torch.cat(labels)  # type: ignore[return-value]


def train_goal_head(head: GoalHead, inputs: tuple[Tensor | None, ...], labels: Tensor, config: GoalHeadConfig,
                    seed: int) -> dict[str, float]:
    """Fit ``head`` by class-balanced binary cross-entropy (``pos_weight`` = negatives / positives, as the
    positives are the few last steps of each goal); reports the loss, accuracy and balanced accuracy on the
    training steps, and the share of positives."""
    n = int(labels.shape[0])
    positives = float(labels.sum())
    pos_weight = torch.tensor((n - positives) / max(positives, 1.0))
    generator = torch.Generator().manual_seed(int(seed))
    optimizer = torch.optim.Adam(head.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    head.train()
    loss = torch.tensor(float("nan"))
    for _ in range(config.iterations if n else 0):
        batch = torch.randint(0, n, (min(config.batch_size, n),), generator=generator)
        args = [x[batch] if x is not None else None for x in inputs]
        loss = F.binary_cross_entropy_with_logits(head(*args), labels[batch], pos_weight=pos_weight)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    head.eval()
    with torch.no_grad():
        pred = (torch.sigmoid(head(*inputs)) > 0.5).float() if n else labels
    pos, neg = labels > 0.5, labels < 0.5
    tpr = float((pred[pos] == 1).float().mean()) if bool(pos.any()) else float("nan")
    tnr = float((pred[neg] == 0).float().mean()) if bool(neg.any()) else float("nan")
    return {"loss": float(loss.detach()), "accuracy": float((pred == labels).float().mean()) if n else float("nan"),
            "balanced_accuracy": 0.5 * (tpr + tnr), "positives": positives / max(n, 1), "steps": float(n)}


def fit_agent_goal_head(agent: Any, demos: Sequence[Any], geodesics: Sequence[np.ndarray], radius: float,
                        config: GoalHeadConfig, seed: int) -> dict[str, float]:
    """Build, train and attach ``agent.goal_head`` on the encoded demonstrations (module docstring)."""
    with torch.random.fork_rng():
        torch.manual_seed(int(seed))
        head = GoalHead(agent.policy.feature_dim, agent.policy.embed_dim, config.hidden_dim)
    head.to(agent.policy.actor.weight.device)
    inputs, labels = demo_training_set(agent, demos, geodesics, radius)
    report = train_goal_head(head, inputs, labels, config, seed)
    agent.goal_head = head.requires_grad_(False).eval()
    return report


__all__ = ["GoalHead", "GoalHeadConfig", "STOP_RULES", "act_with_stop_rule", "check_stop_rule", "choose_action", "demo_training_set",
           "fit_agent_goal_head", "goal_labels", "goal_probability", "goal_similarity", "head_inputs", "train_goal_head"]
