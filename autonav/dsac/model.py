"""The deep siamese actor-critic (seed Fig. 2; Zhu et al. 2017) and its trajectory-aware variant (Fig. 3).

    view  --trunk--> e_v \\
                          concat -> fusion (linear + ReLU) -> scene head k: linear + ReLU [-> LSTM cell]
    goal  --trunk--> e_g /                                               -> policy logits, value

* **Trunk** (shared weights, §3.2): any encoder of the search space (an architecture JSON: SplitNet's
  ``S:c7-c3-c3-c3``, a searched one, or the ResNet-18-style reference), reading RGB-D; its flat feature is
  the embedding. ``frozen`` keeps its weights fixed (the seed freezes an ImageNet ResNet-50).
* **Fusion** (§3.2): one layer on the two embeddings side by side, ``[e_v, e_g]``.
* **Scene-specific heads** (§3.3): one per training scene, each with a policy and a value output; the seed's
  trajectory-aware agent puts an LSTM cell after the scene layer (§4.2), whose state is the recent path.

A batch may mix scenes: every row is routed to its scene's head, so a scene absent from a batch has no
gradient (:func:`clear_absent_heads` makes sure no optimiser step moves it). The recurrent state is one
tensor ``[N, 2, H]`` (the LSTM's h and c; ``[N, 0]`` for feed-forward heads) and, as everywhere in autonav,
``masks[n] = 0`` marks the first step of an episode, where the state is reset before the step.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn

from autonav.errors import EpisodeError
from autonav.sim.agent import NUM_MOTION_ACTIONS

VIEW_KEYS: tuple[str, str] = ("rgb", "depth")
GOAL_KEYS: tuple[str, str] = ("imagegoal", "imagegoal_depth")


class HeadOutput(NamedTuple):
    """Policy logits ``[..., A]``, value ``[...]`` and the recurrent state after the step(s)."""

    logits: Tensor
    value: Tensor
    state: Tensor


class SceneHead(nn.Module):
    """One scene's layers: linear + ReLU, an optional LSTM cell, then the policy and the value."""

    def __init__(self, fusion_dim: int, hidden_dim: int, num_actions: int, recurrent: bool) -> None:
        super().__init__()
        self.layer = nn.Linear(fusion_dim, hidden_dim)
        self.cell = nn.LSTMCell(hidden_dim, hidden_dim) if recurrent else None
        self.policy = nn.Linear(hidden_dim, num_actions)
        self.value = nn.Linear(hidden_dim, 1)

    def forward(self, fused: Tensor, state: Tensor) -> HeadOutput:
        x = torch.relu(self.layer(fused))
        if self.cell is not None:
            h, c = self.cell(x, (state[:, 0], state[:, 1]))
            x, state = h, torch.stack((h, c), dim=1)
        return HeadOutput(self.policy(x), self.value(x).squeeze(-1), state)


class SiameseActorCritic(nn.Module):
    """The network of the module docstring. ``scenes`` names the heads in order (scene ids)."""

    def __init__(self, trunk: nn.Module, feature_dim: int, scenes: Iterable[str], *, fusion_dim: int,
                 hidden_dim: int, head: str = "feedforward", frozen_trunk: bool = False,
                 num_actions: int = NUM_MOTION_ACTIONS) -> None:
        super().__init__()
        if head not in ("feedforward", "lstm"):
            raise ValueError(f"head: expected 'feedforward' or 'lstm', got {head!r}")
        self.scenes = tuple(scenes)
        if not self.scenes or len(set(self.scenes)) != len(self.scenes):
            raise ValueError(f"scenes: expected distinct scene ids, got {self.scenes}")
        self.trunk = trunk
        self.frozen_trunk = bool(frozen_trunk)
        if self.frozen_trunk:
            self.trunk.requires_grad_(False)
        self.fusion = nn.Linear(2 * feature_dim, fusion_dim)
        self.heads = nn.ModuleList(SceneHead(fusion_dim, hidden_dim, num_actions, head == "lstm")
                                   for _ in self.scenes)
        self.head_kind, self.hidden_dim, self.num_actions = head, hidden_dim, num_actions

    @property
    def recurrent(self) -> bool:
        return self.head_kind == "lstm"

    def scene_index(self, scene: str) -> int:
        """The head of ``scene``; a scene the agent was not trained in is one EpisodeError."""
        try:
            return self.scenes.index(scene)
        except ValueError:
            raise EpisodeError(f"scene {scene} has no head in this agent (heads: {', '.join(self.scenes)})") from None

    def trainable_parameters(self) -> list[nn.Parameter]:
        """What an optimiser updates: everything but a frozen trunk."""
        return [p for name, p in self.named_parameters() if not (self.frozen_trunk and name.startswith("trunk."))]

    def initial_state(self, n: int) -> Tensor:
        """The state at an episode start: zeros ``[n, 2, H]`` (``[n, 0]`` without LSTM)."""
        size = self.hidden_dim if self.recurrent else 0
        return torch.zeros(n, 2, size) if self.recurrent else torch.zeros(n, 0)

    # -- the pieces ------------------------------------------------------------------------------------
    def embed(self, images: Tensor) -> Tensor:
        """Trunk embeddings ``[..., D]`` of RGB-D images ``[..., 4, H, W]`` (shared by view and goal)."""
        lead = images.shape[:-3]
        flat = images.reshape(-1, *images.shape[-3:])
        if self.frozen_trunk:
            with torch.no_grad():
                out = self.trunk(flat).feature
        else:
            out = self.trunk(flat).feature
        return out.reshape(*lead, out.shape[-1])

    def fuse(self, view: Tensor, goal: Tensor) -> Tensor:
        """The fusion layer on ``[e_v, e_g]`` (§3.2)."""
        return torch.relu(self.fusion(torch.cat((view, goal), dim=-1)))

    def heads_step(self, fused: Tensor, scenes: Tensor, state: Tensor, masks: Tensor) -> HeadOutput:
        """One step of the scene heads for ``N`` rows, each routed to its scene's head; ``masks = 0`` resets
        a row's state first (episode start)."""
        state = state * masks.reshape(-1, *([1] * (state.dim() - 1)))
        n = fused.shape[0]
        logits = fused.new_zeros(n, self.num_actions)
        value = fused.new_zeros(n)
        new_state = torch.zeros_like(state)
        for k in torch.unique(scenes).tolist():
            rows = (scenes == k).nonzero(as_tuple=True)[0]
            out = self.heads[k](fused[rows], state[rows])
            logits = logits.index_copy(0, rows, out.logits)
            value = value.index_copy(0, rows, out.value)
            if self.recurrent:
                new_state = new_state.index_copy(0, rows, out.state)
        return HeadOutput(logits, value, new_state)

    def heads_sequence(self, fused: Tensor, scenes: Tensor, state: Tensor, masks: Tensor) -> HeadOutput:
        """The heads over ``(T, N)``: ``fused [T, N, F]``, ``scenes`` and ``masks`` ``[T, N]``, replayed step by
        step from ``state`` (the state at the chunk's start; feed-forward heads run all steps at once)."""
        t_len, n = fused.shape[:2]
        if not self.recurrent:
            out = self.heads_step(fused.reshape(t_len * n, -1), scenes.reshape(-1), state.new_zeros(t_len * n, 0),
                                  masks.reshape(-1))
            return HeadOutput(out.logits.reshape(t_len, n, -1), out.value.reshape(t_len, n), state)
        logits, values = [], []
        for t in range(t_len):
            out = self.heads_step(fused[t], scenes[t], state, masks[t])
            logits.append(out.logits)
            values.append(out.value)
            state = out.state
        return HeadOutput(torch.stack(logits), torch.stack(values), state)

    def forward(self, view: Tensor, goal: Tensor, scenes: Tensor, state: Tensor, masks: Tensor) -> HeadOutput:
        """One step from pictures: ``view`` / ``goal`` ``[N, 4, H, W]``, ``scenes`` / ``masks`` ``[N]``."""
        return self.heads_step(self.fuse(self.embed(view), self.embed(goal)), scenes, state, masks)


def clear_absent_heads(model: SiameseActorCritic, scenes: Tensor) -> None:
    """Drop the gradients of the heads of scenes not in ``scenes``, so that no optimiser step (momentum, weight
    decay) moves them: a step in scene A leaves scene B's head bitwise unchanged (STYLE.md item 9)."""
    present = set(torch.unique(scenes).tolist())
    for k, head in enumerate(model.heads):
        if k not in present:
            for p in head.parameters():
                p.grad = None


def images_of(obs: Mapping[str, Any], keys: tuple[str, str]) -> Tensor:
    """RGB-D input ``[N, 4, H, W]`` from an observation dict (the project's normalisation:
    :func:`autonav.policy.agent.observations_to_image`), for the view (``VIEW_KEYS``) or the goal (``GOAL_KEYS``)."""
    from autonav.policy.agent import observations_to_image

    return observations_to_image({"rgb": obs[keys[0]], "depth": obs[keys[1]]})


def stored_images(rgb: Tensor, depth: Tensor) -> Tensor:
    """RGB-D input ``[..., 4, H, W]`` from stored ``rgb`` uint8 ``[..., H, W, 3]`` and ``depth`` ``[..., H, W, 1]``
    (any float dtype), normalised as :func:`images_of` does."""
    x = torch.cat((rgb.float() / 255.0, depth.float()), dim=-1)
    return x.movedim(-1, -3).contiguous()


def act(logits: Tensor, temperature: float, generator: torch.Generator | None = None) -> Tensor:
    """Actions from logits: argmax at temperature 0, else sampled from ``softmax(logits / T)``."""
    if temperature <= 0:
        return logits.argmax(-1)
    probs = torch.softmax(logits / temperature, dim=-1)
    return torch.multinomial(probs, 1, generator=generator).squeeze(-1)


__all__ = ["GOAL_KEYS", "HeadOutput", "SceneHead", "SiameseActorCritic", "VIEW_KEYS", "act", "clear_absent_heads",
           "images_of", "stored_images"]
