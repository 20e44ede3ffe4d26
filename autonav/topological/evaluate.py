"""Scoring the topological agent on ImageNav: the evaluation policy, node statistics and graph pictures.

Evaluation goes through :func:`autonav.evaluation.evaluate` like every other agent. The policy below
keeps each episode's GRU state in ``state.memory`` and lets the agent's own graph memory (batch of one)
follow the episode; at the end it reports the episode's node count (``nodes``: nodes held at the end,
``nodes_added``: nodes ever created) as extra record columns, which :func:`node_statistics` turns into the
supplement's "mean and maximum number of nodes per episode".

:func:`record_graph_episodes` replays a few episodes in this process and keeps what the picture of the
supplement's Figure 2 needs: where each node was stored, the edges, the localised node and both
decoders' attention over the nodes at every step.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from autonav.envs.config import ImageNavConfig
from autonav.episodes import Episode, generate_episodes
from autonav.evaluation import EvalResult, EvalState, evaluate, make_env, run_episode
from autonav.policy import NO_ACTION
from autonav.topological.agent import TopologicalAgent
from autonav.topological.config import TopologicalConfig
from autonav.topological.failures import GoalSightings, observe_state, stopped_at_end
from autonav.topological.goal_head import act_with_stop_rule, goal_similarity


class TopologicalEvalPolicy:
    """``policy(obs, state) -> action`` for :func:`autonav.evaluation.evaluate` (argmax or sampled actions).

    Picklable (the agent's tensors travel to spawn workers); one instance runs one episode at a time.
    """

    def __init__(self, agent: TopologicalAgent, deterministic: bool = True, seed: int = 0,
                 sightings: tuple[float, float] | None = None) -> None:
        self.agent = agent.eval()
        self.deterministic = deterministic
        self.seed = seed
        self.sightings = sightings
        """``(success_distance, hfov)``: log the goal sightings of the failure breakdown (:mod:`.failures`)."""

    def __getstate__(self) -> dict[str, Any]:
        self.agent.reset_memory()  # the live memories stay behind; a worker starts with none
        return dict(self.__dict__)

    def __setstate__(self, state: dict[str, Any]) -> None:
        torch.set_num_threads(1)  # one thread per evaluation worker process
        self.__dict__.update(state)

    def __call__(self, obs: dict[str, Any], state: EvalState) -> int:
        mem = state.memory
        agent = self.agent
        device = agent.policy.actor.weight.device
        if not mem:
            agent.reset_memory()
            mem["hidden"] = agent.policy.initial_hidden(1)
            mem["prev"] = torch.tensor([NO_ACTION], device=device)
            episode_seed = zlib.crc32(state.episode.episode_id.encode())
            mem["generator"] = torch.Generator(device=device).manual_seed(self.seed * 1_000_003 + episode_seed)
            mem["added"] = 0
            if self.sightings is not None:
                mem["sightings"] = GoalSightings(*self.sightings)
        masks = torch.tensor([0.0 if state.step == 0 else 1.0], device=device)
        with torch.no_grad():
            features, context = agent.encode_step(obs, masks)
            out, p_goal = act_with_stop_rule(agent, features, context, mem["prev"], mem["hidden"], masks,
                                             self.deterministic, mem["generator"])
        if "sightings" in mem:
            observe_state(mem["sightings"], state, goal_similarity(agent), None if p_goal is None else float(p_goal[0]))
        mem["hidden"], mem["prev"] = out.hidden, out.action
        mem["features"], mem["context"] = features, context
        if agent.memory is not None and agent.last_update is not None and bool(agent.last_update.added[0]):
            mem["added"] += 1
        return int(out.action[0])

    def episode_extras(self, state: EvalState) -> dict[str, float]:
        """Extra record columns: nodes held at the end and nodes ever added (none for the memory-less agent)."""
        out: dict[str, float] = {}
        sightings = state.memory.get("sightings")
        if sightings is not None:  # the failure breakdown's columns; the final pose is seen too (after a move)
            stopped = stopped_at_end(state)
            if not stopped:
                observe_state(sightings, state)
            out.update(sightings.columns(stopped))
        memory = self.agent.memory
        if memory is None:  # the memory-less agent: no node columns
            return out
        return {**out, "nodes": float(memory.num_nodes()[0]), "nodes_added": float(state.memory.get("added", 0))}


def imagenav_config(config: TopologicalConfig | ImageNavConfig, sim_config: Any = None) -> ImageNavConfig:
    """The ImageNav env of an evaluation: ``config`` itself (e.g. an agent's ``TaskSpec.env_config()``), or the
    topological section's task on the camera ``sim_config``."""
    if isinstance(config, ImageNavConfig):
        return config
    return config.task.env_config(sim_config)


def episodes_for(config: TopologicalConfig, sim_config: Any, split: str, num: int, seed: int,
                 bands: Sequence[str] | None = None, episodes_per_scene: int = 10) -> list[Episode]:
    """ImageNav episodes of ``split`` in the task's bands (3-5 m by default), deterministic in ``seed``."""
    return generate_episodes(split, num, seed=seed, bands=list(bands or config.task.bands),
                             episodes_per_scene=episodes_per_scene, sim_config=sim_config)


def evaluate_topological(
    agent: TopologicalAgent,
    episodes: Sequence[Episode],
    config: TopologicalConfig | ImageNavConfig,
    sim_config: Any = None,
    *,
    deterministic: bool = True,
    workers: int = 0,
    seed: int = 0,
    split: str = "test",
    record_trajectories: bool = False,
    progress: Callable[[int], None] | None = None,
) -> EvalResult:
    """Run the agent on ImageNav ``episodes`` (goal picture in RGB-D), in ``workers`` processes.

    ``config``: the topological section (its task on the camera ``sim_config``) or the ImageNav env itself.
    """
    env_config = imagenav_config(config, sim_config)
    view = 360.0 if env_config.panorama else float(env_config.sim.hfov)
    policy = TopologicalEvalPolicy(agent, deterministic=deterministic, seed=seed,
                                   sightings=(float(env_config.success_distance), view))
    return evaluate(policy, episodes, "imagenav", env_config, split=split,
                    num_workers=workers, record_trajectories=record_trajectories, progress=progress)


def node_statistics(records: Sequence[Any]) -> dict[str, float]:
    """Mean and maximum nodes per episode (held at the end, and ever added) over the records."""
    rows = [r.as_dict() if hasattr(r, "as_dict") else dict(r) for r in records]
    nodes = [float(r["nodes"]) for r in rows if "nodes" in r]
    added = [float(r["nodes_added"]) for r in rows if "nodes_added" in r]
    steps = [float(r["steps"]) for r in rows if "nodes" in r]
    if not nodes:
        return {}
    return {"mean_nodes": float(np.mean(nodes)), "max_nodes": float(np.max(nodes)),
            "mean_nodes_added": float(np.mean(added)), "max_nodes_added": float(np.max(added)),
            "mean_steps": float(np.mean(steps))}


@dataclass
class GraphStep:
    """The memory and the attention at one step of a recorded episode."""

    pose: tuple[float, float, float]
    current: int
    valid: np.ndarray  # [N] bool
    adjacency: np.ndarray  # [N, N] bool
    attention_current: np.ndarray  # [N], F_dec1's weights over the nodes
    attention_goal: np.ndarray  # [N], F_dec2's


@dataclass
class GraphEpisode:
    """One recorded episode: where nodes were stored, and every step's graph and attention."""

    episode: Episode
    metrics: dict[str, Any]
    node_xy: dict[int, tuple[float, float]] = field(default_factory=dict)
    """Slot -> position of the view the node's embedding was last taken from."""
    steps: list[GraphStep] = field(default_factory=list)
    trajectory: list[tuple[float, float, float]] = field(default_factory=list)


def record_graph_episodes(agent: TopologicalAgent, episodes: Sequence[Episode],
                          config: TopologicalConfig | ImageNavConfig, sim_config: Any = None, split: str = "test",
                          deterministic: bool = True) -> list[GraphEpisode]:
    """Play ``episodes`` in this process with the memory agent and keep the graph of every step
    (``config``, ``sim_config``: as :func:`evaluate_topological` takes them)."""
    if not agent.use_memory:
        raise ValueError("record_graph_episodes: the memory-less agent has no graph to draw")
    env = make_env("imagenav", imagenav_config(config, sim_config), split)
    policy = TopologicalEvalPolicy(agent, deterministic=deterministic)
    out: list[GraphEpisode] = []
    try:
        for episode in episodes:
            record = GraphEpisode(episode=episode, metrics={})

            def recording_policy(obs: dict[str, Any], state: EvalState, record: GraphEpisode = record) -> int:
                action = policy(obs, state)
                memory, update = agent.memory, agent.last_update
                assert memory is not None and update is not None
                slot = int(memory.current[0])
                pose = state.agent
                if bool(update.added[0]) or slot not in record.node_xy:
                    record.node_xy[slot] = (float(pose.x), float(pose.y))
                with torch.no_grad():
                    w_t, w_g = agent.policy.attention_weights(state.memory["features"], state.memory["context"])
                record.steps.append(GraphStep(
                    pose=(float(pose.x), float(pose.y), float(pose.yaw)), current=slot,
                    valid=memory.valid[0].cpu().numpy().copy(), adjacency=memory.adjacency[0].cpu().numpy().copy(),
                    attention_current=w_t[0].cpu().numpy(), attention_goal=w_g[0].cpu().numpy()))
                return action

            metrics = run_episode(env, recording_policy, episode)
            record.metrics = metrics.as_dict()
            record.trajectory = list(env.trajectory)
            out.append(record)
    finally:
        env.close()
    return out


def with_capacity(agent: TopologicalAgent, capacity: int) -> TopologicalAgent:
    """The same trained agent with another node limit N (supplement Table 3): only the tensor size changes.

    The navigation module's weights do not depend on N (GCN, attention and the actor work per node), so
    the agent is rebuilt with a policy of the new capacity carrying the same state dict.
    """
    from autonav.topological.navigation import TopologicalPolicy

    old = agent.policy
    policy = TopologicalPolicy(old.feature_dim, old.embed_dim, capacity, old.num_actions,
                               dataclasses.replace(old.config))
    policy.load_state_dict(old.state_dict())
    policy.eval()
    rebuilt = TopologicalAgent(agent.encoder["vis"], agent.localization, policy, agent.threshold).eval()
    rebuilt.goal_head, rebuilt.stop_rule, rebuilt.stop_threshold = agent.goal_head, agent.stop_rule, agent.stop_threshold
    return rebuilt


__all__ = ["GraphEpisode", "GraphStep", "TopologicalEvalPolicy", "episodes_for", "evaluate_topological",
           "imagenav_config", "node_statistics", "record_graph_episodes", "with_capacity"]
