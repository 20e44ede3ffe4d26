"""A trained agent on disk (``agent.pt``) and as an evaluation policy.

``agent.pt`` is what `autonav retrain` writes after each stage and what `autonav eval` loads. It is one
atomic ``torch.save`` of plain data and tensors, so ``torch.load(..., weights_only=True)`` reads it::

    format, format_version      "autonav-agent", 2
    architecture                the architecture JSON document (space, ops, in/out sizes, params, MACs)
    feature_dim                 width of the encoder's flat feature
    encoder                     state dict of the standalone encoder (``build_encoder(arch, feature_dim)``)
    policy                      state dict of the RecurrentPolicy
    hidden_size, num_actions, goal_dim   the policy's shape
    channels                    observation keys stacked into the encoder input, e.g. ["rgb", "depth"]
    blind                       the control agent: its encoder sees only zeros
    feature_source              what the policy reads: "map" (the flattened conv map) or "projection"
                                (the encoder's linear projection f(o_t)); absent in older files: "projection"
    action_embed_dim            width of the policy's previous-action embedding (0: no such input;
                                absent in older files: 32)
    stage                       the last stage the agent went through: "bc", "dagger" or "ppo"
    config                      the agent's task spec (:class:`~autonav.envs.task.TaskSpec` as plain data:
                                the env, step limit, reward, success distance and episode bands `autonav eval`
                                rebuilds), not the experiment config tree
    temperature                 the action rule it was validated with (0: argmax; else sampled at that
                                temperature), the default of `autonav eval`
    provenance                  free-form plain data (seed, stages, encoder source, validation)

Format 1 (still read) stored the whole resolved experiment config tree under ``config``: the loader derives the
task spec from its ``sim`` and ``retrain`` sections alone (:func:`task_from_search_tree`, no
``ExperimentConfig`` is built, so a later change of the config schema cannot make such an agent unloadable)
and the temperature from ``retrain.temperature`` (absent: argmax).

Loading rebuilds the encoder from the architecture and checks the weights against it tensor by tensor,
so a checkpoint whose weights belong to another architecture is a one-line
:class:`~autonav.errors.CheckpointError` naming the first tensor that differs, never a traceback.
"""

from __future__ import annotations

import hashlib
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from autonav.envs.task import TaskSpec, parse_section, tree_section
from autonav.episodes import Episode
from autonav.errors import AutonavError, CheckpointError
from autonav.evaluation import EvalState
from autonav.policy import (
    NO_ACTION,
    RGBD,
    RecurrentPolicy,
    observations_to_image,
    pointgoal_from_observations,
)
from autonav.policy.recurrent import POINTGOAL_DIM
from autonav.search_space import (
    Architecture,
    architecture_from_dict,
    architecture_to_dict,
    build_encoder,
)
from autonav.sim.agent import NUM_MOTION_ACTIONS
from autonav.utils.checkpoint import load_checkpoint, save_checkpoint

AGENT_FORMAT = "autonav-agent"
AGENT_FORMAT_VERSION = 2
READABLE_VERSIONS: tuple[int, ...] = (1, 2)
"""Format versions :func:`load_agent` reads (1: the config tree instead of the task spec)."""
FEATURE_SOURCES: tuple[str, ...] = ("map", "projection")
"""What the policy reads from the frozen encoder (see :func:`frozen_view`)."""


class MapView(nn.Module):
    """The frozen conv encoder's flattened feature map as the policy's input, skipping its projection.

    Stage 1 trains the projection ``f(o_t)`` through the feature-prediction loss only (AN-Eq. 8: D, S, R and E
    read the map), so a frozen projection passes on whatever AN-Eq. 8 found useful. Reading the map instead
    lets behavioural cloning, DAgger and PPO train the projection (the policy's ``visual_fc``) for the task,
    with the conv layers still frozen (seed §3.1), as SplitNet does.
    """

    def __init__(self, encoder: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder

    def forward(self, x: Tensor) -> Any:
        from autonav.search_space.encoder import EncoderOutput

        feature_map = self.encoder.forward_features(x)
        return EncoderOutput(feature_map, feature_map.flatten(1))


class BlindEncoder(nn.Module):
    """The ``--blind`` control: the wrapped encoder gets an all-zero image, so its feature is a constant.

    If a blind agent navigates as well as a sighted one, the encoder did not matter; the gap between the
    two is what the visual encoder buys.
    """

    def __init__(self, encoder: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder

    def forward(self, x: Tensor) -> Any:
        return self.encoder(torch.zeros_like(x))


def frozen_view(encoder: nn.Module, blind: bool, feature_source: str = "projection") -> nn.Module:
    """What the policy actually looks through: the encoder's projection or its flat map, fed zeros if blind."""
    if feature_source not in FEATURE_SOURCES:
        raise ValueError(f"feature_source: expected one of {list(FEATURE_SOURCES)}, got {feature_source!r}")
    view = MapView(encoder) if feature_source == "map" else encoder
    return BlindEncoder(view) if blind else view


def view_dim(encoder: nn.Module, feature_source: str) -> int:
    """Width of the vector :func:`frozen_view` hands the policy."""
    if feature_source == "map":
        return int(encoder.projection.in_features)
    return int(encoder.projection.out_features)


def state_digest(module: nn.Module) -> str:
    """SHA-256 of a module's state (names, shapes, bytes): identifies the features a policy learned on."""
    digest = hashlib.sha256()
    for name, tensor in module.state_dict().items():
        digest.update(name.encode())
        digest.update(str(tuple(tensor.shape)).encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


@dataclass
class TrainedAgent:
    """An agent in memory: the architecture, the frozen encoder, the policy and how to feed them."""

    arch: Architecture
    feature_dim: int
    encoder: nn.Module
    policy: RecurrentPolicy
    channels: tuple[str, ...] = RGBD
    blind: bool = False
    stage: str = "bc"
    config: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)
    feature_source: str = "projection"
    task: TaskSpec | None = None
    """The task it is trained for; None: derived from ``config`` (the experiment config tree the retrain passes)."""
    temperature: float | None = None
    """Its validated action rule (0: argmax); None: ``config``'s ``retrain.temperature`` (absent: 0)."""

    @property
    def view(self) -> nn.Module:
        """The encoder as the policy sees it (its map or projection; zero input when blind)."""
        return frozen_view(self.encoder, self.blind, self.feature_source)

    def task_spec(self, where: str = "agent") -> TaskSpec:
        """The task spec ``agent.pt`` stores: ``task``, else derived from the ``config`` tree."""
        return self.task if self.task is not None else task_from_search_tree(self.config, where)

    def acting_temperature(self) -> float:
        """The temperature it was validated at (the default action rule of `autonav eval`)."""
        if self.temperature is not None:
            return float(self.temperature)
        return legacy_temperature(self.config)


def task_from_search_tree(tree: Mapping[str, Any], where: str) -> TaskSpec:
    """A GRU agent's PointNav task from a experiment config tree (a format-1 ``config``, or the retrain's own).

    Reads ``sim`` and ``retrain.max_steps`` / ``retrain.reward`` only, each with the default a experiment config
    gives it; the rest of the tree is not parsed. Equals ``TaskSpec.from_env_config(task_config(config))``.
    """
    from autonav.envs.config import PointNavConfig, RewardConfig
    from autonav.retrain.config import RetrainConfig
    from autonav.sim.simulator import SimConfig

    if not isinstance(tree, Mapping):
        raise CheckpointError(f"{where}: stored config: expected a mapping, got {type(tree).__name__}")
    sim = parse_section(SimConfig, tree_section(tree, "sim", where), "sim", where)
    retrain = tree_section(tree, "retrain", where)
    reward = parse_section(RewardConfig, tree_section(tree, "retrain.reward", where), "retrain.reward", where)
    max_steps = retrain.get("max_steps", RetrainConfig().max_steps)
    if isinstance(max_steps, bool) or not isinstance(max_steps, int):
        raise CheckpointError(f"{where}: stored config is invalid (retrain.max_steps: expected int, got {max_steps!r})")
    try:
        return TaskSpec.from_env_config(PointNavConfig(sim=sim, max_steps=max_steps, reward=reward))
    except ValueError as err:
        raise CheckpointError(f"{where}: stored config is invalid (retrain.{err})") from None


def legacy_temperature(tree: Mapping[str, Any] | None) -> float:
    """``retrain.temperature`` of a experiment config tree; trees from before that setting: 0 (argmax)."""
    retrain = (tree or {}).get("retrain") or {}
    return float(retrain.get("temperature", 0.0))


def save_agent(path: str | Path, agent: TrainedAgent) -> None:
    """Write ``agent`` as ``agent.pt`` (atomic; format in the module docstring)."""
    record = architecture_to_dict(agent.arch, feature_dim=agent.feature_dim)
    task = agent.task_spec(str(path))
    save_checkpoint(Path(path), {
        "format": AGENT_FORMAT,
        "format_version": AGENT_FORMAT_VERSION,
        "architecture": record,
        "feature_dim": agent.feature_dim,
        "encoder": agent.encoder.state_dict(),
        "policy": agent.policy.state_dict(),
        "hidden_size": agent.policy.hidden_size,
        "num_actions": agent.policy.num_actions,
        "goal_dim": agent.policy.goal_dim,
        "channels": list(agent.channels),
        "blind": agent.blind,
        "feature_source": agent.feature_source,
        "action_embed_dim": agent.policy.action_embed_dim,
        "stage": agent.stage,
        "config": task.to_dict(),
        "temperature": agent.acting_temperature(),
        "provenance": agent.provenance,
    })


def check_weights(module: nn.Module, state: Mapping[str, Any], what: str, where: str, load: bool = True) -> None:
    """Load ``state`` into ``module`` strictly; any mismatch is one CheckpointError naming the first tensor.

    NaN or infinite weights are refused too (a diverged run's file made the policy's sampling fail with a
    "probability tensor" traceback). ``load=False`` only compares: ``module`` may live on the meta device.
    """
    if not isinstance(state, Mapping):
        raise CheckpointError(f"{where}: {what} weights are not a state dict")
    expected = module.state_dict()
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    if missing:
        raise CheckpointError(f"{where}: {what} weights do not match: {missing[0]!r} is missing "
                              f"({len(missing)} missing, {len(unexpected)} unexpected)")
    if unexpected:
        raise CheckpointError(f"{where}: {what} weights do not match: unexpected tensor {unexpected[0]!r}")
    for key, tensor in expected.items():
        got = state[key]
        if not isinstance(got, Tensor) or tuple(got.shape) != tuple(tensor.shape):
            shape = list(got.shape) if isinstance(got, Tensor) else type(got).__name__
            raise CheckpointError(f"{where}: {what} weights do not match: {key} is {shape} in the checkpoint "
                                  f"but {list(tensor.shape)} in the model")
        if got.is_floating_point() and not bool(torch.isfinite(got).all()):
            raise CheckpointError(f"{where}: {what} weights hold NaN or inf ({key}); the run that wrote this file "
                                  "diverged: retrain it (with a lower learning rate)")
    if load:
        module.load_state_dict(state)


def check_sensors(channels: Any, arch: Architecture, where: str) -> None:
    """The observation keys an agent stacks must be known sensors that add up to its encoder's input."""
    from autonav.policy.agent import num_input_channels

    if not isinstance(channels, (list, tuple)) or not all(isinstance(c, str) for c in channels) or not channels:
        raise CheckpointError(f"{where}: channels: expected a list of sensor names, got {channels!r}")
    try:
        total = num_input_channels(channels)
    except ValueError as err:
        raise CheckpointError(f"{where}: channels: {err}") from None
    if total != arch.in_channels:
        raise CheckpointError(f"{where}: channels {list(channels)} stack {total} input channels but the encoder "
                              f"({arch.to_string()}) takes {arch.in_channels}")


def check_image_size(agent: TrainedAgent, height: int, width: int, where: str) -> None:
    """The environment must render the image size the agent's encoder was built for."""
    if tuple(agent.arch.image_size) != (height, width):
        raise CheckpointError(f"{where}: the agent's encoder takes {list(agent.arch.image_size)} images but its "
                              f"config renders {[height, width]} (sim.height, sim.width)")


def _build_agent(arch: Architecture, state: Mapping[str, Any], source: str) -> tuple[nn.Module, RecurrentPolicy]:
    """The encoder and policy an ``agent.pt`` describes (on the current default device), weights not loaded."""
    encoder = build_encoder(arch, int(state["feature_dim"]))
    policy = RecurrentPolicy(view_dim(encoder, source), int(state["goal_dim"]), int(state["num_actions"]),
                             int(state["hidden_size"]), action_embed_dim=int(state.get("action_embed_dim", 32)))
    return encoder, policy


def load_agent(path: str | Path, state: Mapping[str, Any] | None = None) -> TrainedAgent:
    """Read ``agent.pt``, rebuild encoder and policy, and check every weight against the architecture.

    ``state``: the file's contents when the caller has read them already (`autonav eval` does).
    """
    path = Path(path)
    state = state if state is not None else load_checkpoint(path)
    if state.get("format") != AGENT_FORMAT:
        raise CheckpointError(f"{path}: not an agent checkpoint (format={state.get('format')!r}; "
                              "expected the agent.pt that `autonav retrain` writes)")
    version = state.get("format_version")
    if isinstance(version, bool) or version not in READABLE_VERSIONS:
        raise CheckpointError(f"{path}: format_version {version!r} is not supported (this autonav reads agent "
                              f"format versions {', '.join(map(str, READABLE_VERSIONS))})")
    required = ("architecture", "feature_dim", "encoder", "policy", "hidden_size", "num_actions", "goal_dim",
                "channels", "blind", "stage") + (("config", "temperature") if version >= 2 else ())
    for key in required:
        if key not in state:
            raise CheckpointError(f"{path}: {key}: required field is missing")
    if version >= 2:
        config: dict[str, Any] = {}
        task = TaskSpec.parse(state["config"], str(path))
        temperature = state["temperature"]
        if isinstance(temperature, bool) or not isinstance(temperature, (int, float)) or not temperature >= 0:
            raise CheckpointError(f"{path}: temperature: expected a number >= 0, got {temperature!r}")
    else:  # format 1: the whole experiment config tree; only its task settings are read
        config = dict(state.get("config") or {})
        task = task_from_search_tree(config, str(path))
        temperature = legacy_temperature(config)
    source = state.get("feature_source", "projection")
    if source not in FEATURE_SOURCES:
        raise CheckpointError(f"{path}: feature_source: expected one of {list(FEATURE_SOURCES)}, got {source!r}")
    try:
        arch = architecture_from_dict(state["architecture"], f"{path}: architecture")
        with torch.device("meta"):  # shapes first, allocating nothing: `hidden_size: 10**7` must not allocate
            encoder, policy = _build_agent(arch, state, source)
        check_sensors(state["channels"], arch, str(path))
        check_weights(encoder, state["encoder"], f"encoder ({arch.to_string()})", str(path), load=False)
        check_weights(policy, state["policy"], "policy", str(path), load=False)
        encoder, policy = _build_agent(arch, state, source)
    except (ValueError, TypeError, RuntimeError, OverflowError) as err:
        raise CheckpointError(f"{path}: cannot rebuild the agent ({str(err).splitlines()[0]})") from None
    except CheckpointError:
        raise
    except AutonavError as err:
        raise CheckpointError(str(err)) from None
    check_weights(encoder, state["encoder"], f"encoder ({arch.to_string()})", str(path))
    check_weights(policy, state["policy"], "policy", str(path))
    encoder.eval()
    policy.eval()
    return TrainedAgent(arch=arch, feature_dim=int(state["feature_dim"]), encoder=encoder, policy=policy,
                        channels=tuple(state["channels"]), blind=bool(state["blind"]), stage=str(state["stage"]),
                        config=config, provenance=dict(state.get("provenance") or {}),
                        feature_source=source, task=task, temperature=float(temperature))


def _episode_generator(episode_id: str, seed: int) -> torch.Generator:
    """The action sampler of one episode: a function of ``(seed, episode id)`` alone, so a sampled
    evaluation does not depend on how episodes are spread over workers or env slots."""
    key = zlib.crc32(episode_id.encode()) ^ (seed * 0x9E3779B1 & 0xFFFFFFFF)
    return torch.Generator().manual_seed(int(key))


class AgentPolicy:
    """A trained agent as an :func:`autonav.evaluation.evaluate` policy (picklable for worker processes).

    The GRU state, the episode's action generator and the previous action live in ``state.memory``, so
    one object serves every episode. ``temperature`` 0 takes the argmax action; otherwise actions are
    sampled from ``softmax(logits / temperature)`` with a generator seeded by ``(seed, episode_id)``, so a
    sampled evaluation gives the same result whatever the number of workers. Unpickled in a worker it
    runs one torch thread: the workers are the parallelism.
    """

    def __init__(self, encoder: nn.Module, policy: RecurrentPolicy, channels: Sequence[str] = RGBD,
                 blind: bool = False, temperature: float = 0.0, seed: int = 0,
                 feature_source: str = "projection") -> None:
        if not temperature >= 0:
            raise ValueError(f"temperature must be >= 0 (0: argmax), got {temperature}")
        self.view = frozen_view(encoder, blind, feature_source)
        self.policy = policy
        self.channels = tuple(channels)
        self.seed = seed
        self.temperature = float(temperature)

    @classmethod
    def from_agent(cls, agent: TrainedAgent, temperature: float = 0.0, seed: int = 0) -> AgentPolicy:
        return cls(agent.encoder, agent.policy, agent.channels, agent.blind, temperature, seed, agent.feature_source)

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        torch.set_num_threads(1)

    @torch.no_grad()
    def __call__(self, obs: dict[str, Any], state: EvalState) -> int:
        memory = state.memory
        if "hidden" not in memory:
            self.view.eval()
            self.policy.eval()
            memory["hidden"] = self.policy.initial_hidden(1)
            memory["generator"] = _episode_generator(state.episode.episode_id, self.seed)
        feature = self.view(observations_to_image(obs, self.channels)).feature
        goal = pointgoal_from_observations(obs)
        prev = torch.tensor([NO_ACTION if state.prev_action is None else int(state.prev_action)])
        mask = torch.tensor([0.0 if state.step == 0 else 1.0])
        out = self.policy.act(feature, goal, prev, memory["hidden"], mask, generator=memory["generator"],
                              temperature=self.temperature)
        memory["hidden"] = out.hidden
        return int(out.action.item())


class BatchedAgentPolicy:
    """A trained agent acting for ``N`` env slots at once: one batched encoder + GRU forward per step
    (an :class:`autonav.evaluation.BatchPolicy`, for :func:`autonav.evaluation.evaluate_batched`).

    Each slot keeps its own GRU state, previous action and per-episode sampler, seeded as
    :class:`AgentPolicy` seeds it, so both give the same actions up to the float rounding of a batch.
    After each :meth:`act`, ``last_features`` holds what the policy read (DAgger stores it).
    """

    def __init__(self, agent: TrainedAgent, temperature: float = 0.0, seed: int = 0) -> None:
        if not temperature >= 0:
            raise ValueError(f"temperature must be >= 0 (0: argmax), got {temperature}")
        self.view = frozen_view(agent.encoder, agent.blind, agent.feature_source)
        self.policy = agent.policy
        self.channels = tuple(agent.channels)
        self.temperature = float(temperature)
        self.seed = seed
        self.last_features: Tensor | None = None
        self.begin(1)

    def begin(self, num_envs: int) -> None:
        self.view.eval()
        self.policy.eval()
        self.hidden = self.policy.initial_hidden(num_envs)
        self.prev = torch.full((num_envs,), NO_ACTION, dtype=torch.long)
        self.masks = torch.zeros(num_envs)
        self.generators: list[torch.Generator | None] = [None] * num_envs

    def start_episode(self, slot: int, episode: Episode, generator: torch.Generator | None = None) -> None:
        """``slot`` starts ``episode``: its GRU state and previous action restart at the next step, and its
        actions are drawn from ``generator`` (default: the per-episode sampler :class:`AgentPolicy` uses)."""
        self.masks[slot] = 0.0
        self.prev[slot] = NO_ACTION
        self.generators[slot] = generator if generator is not None else _episode_generator(episode.episode_id, self.seed)

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray], slots: slice | None = None) -> np.ndarray:
        """Actions of the slots ``slots`` (all when None) for their stacked observations ``obs``."""
        sl = slice(None) if slots is None else slots
        feature = self.view(observations_to_image(obs, self.channels)).feature
        self.last_features = feature
        logits, _, hidden = self.policy.forward_step(feature, pointgoal_from_observations(obs), self.prev[sl],
                                                      self.hidden[:, sl], self.masks[sl])
        self.hidden[:, sl] = hidden
        actions = choose_actions(logits, self.temperature, self.generators[sl])
        self.prev[sl] = torch.as_tensor(actions, dtype=torch.long)
        self.masks[sl] = 1.0
        return actions


def choose_actions(logits: Tensor, temperature: float, generators: Sequence[torch.Generator | None]) -> np.ndarray:
    """One action per row: the argmax at temperature 0, else a draw from ``softmax(logits / T)`` with that
    row's own generator (rows without one, idle slots, take the argmax)."""
    greedy = logits.argmax(dim=-1)
    if temperature == 0:
        return greedy.numpy()
    # The same arithmetic as ActorCriticMixin.act, so batched and single-env sampling draw alike.
    probs = torch.log_softmax(logits, dim=-1).exp() if temperature == 1.0 else torch.softmax(logits / temperature, dim=-1)
    actions = greedy.clone()
    for row, generator in enumerate(generators):
        if generator is not None:
            actions[row] = torch.multinomial(probs[row], 1, generator=generator)[0]
    return actions.numpy()


def new_policy(feature_dim: int, hidden_size: int, seed: int, action_embed_dim: int = 32) -> RecurrentPolicy:
    """A freshly initialised PointNav policy, its weights fixed by ``seed`` alone (global RNG untouched).

    ``feature_dim`` is the width of what the policy reads (:func:`view_dim`); ``action_embed_dim=0`` gives
    it no previous-action input.
    """
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return RecurrentPolicy(feature_dim, POINTGOAL_DIM, NUM_MOTION_ACTIONS, hidden_size,
                               action_embed_dim=action_embed_dim)


__all__ = [
    "AGENT_FORMAT",
    "AGENT_FORMAT_VERSION",
    "AgentPolicy",
    "BatchedAgentPolicy",
    "BlindEncoder",
    "FEATURE_SOURCES",
    "MapView",
    "READABLE_VERSIONS",
    "TrainedAgent",
    "check_image_size",
    "check_sensors",
    "check_weights",
    "choose_actions",
    "frozen_view",
    "legacy_temperature",
    "load_agent",
    "new_policy",
    "save_agent",
    "state_digest",
    "task_from_search_tree",
    "view_dim",
]
