"""`autonav eval` for a topological agent's ``agent.pt``: ImageNav scores, node statistics, graph pictures.

The command (:mod:`autonav.commands.eval`) reaches it through the agent registry (kind ``topological``,
:mod:`autonav.agents.topological`): it loads the checkpoint, makes the episodes from the agent's task spec
and hands them to :class:`TopologicalEvaluation`; no experiment config is parsed.

Writes ``results.json`` (the same summary, per-band and per-episode layout as for the GRU agent, plus
``nodes``: mean and maximum nodes per episode), ``<stem>_spl_vs_distance.png`` and, for the first
``--maps`` episodes, ``<stem>_graphs/graph_<id>_<outcome>_<n>nodes.png`` (memory and attention on the map).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from autonav.errors import CheckpointError, ConfigError
from autonav.episodes import Episode

if TYPE_CHECKING:
    from autonav.envs.task import TaskSpec
    from autonav.evaluation import EvalResult, EvalRun
    from autonav.topological.checkpoint import TopologicalCheckpoint


def parse_max_nodes(text: str | None, max_steps: int) -> int | None:
    """``--max-nodes``: an integer >= 1, or ``inf`` (one slot per step: nothing is ever evicted)."""
    if text is None:
        return None
    if text.strip().lower() in ("inf", "none", "unbounded"):
        return max_steps + 1
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"--max-nodes: expected an integer >= 1 or 'inf', got {text!r}") from None
    if value < 1:
        raise ConfigError(f"--max-nodes: expected an integer >= 1 or 'inf', got {text!r}")
    return value


class TopologicalEvaluation:
    """A topological agent set up for `autonav eval` (an :class:`~autonav.evaluation.Evaluation`):
    ImageNav episodes, argmax unless ``--sampled``, node statistics and graph pictures.

    ``max_nodes``: ``--max-nodes`` as given (None: the trained node limit).
    """

    def __init__(self, ckpt: TopologicalCheckpoint, task: TaskSpec, run: EvalRun,
                 max_nodes: str | None = None, stop: str | None = None, stop_threshold: float | None = None) -> None:
        from autonav.topological.checkpoint import TopologicalCheckpoint
        from autonav.topological.evaluate import with_capacity

        if not isinstance(ckpt, TopologicalCheckpoint):
            raise CheckpointError(f"{run.checkpoint}: the topological evaluator needs a topological agent, got "
                                  f"{type(ckpt).__name__} (another agent kind's checkpoint)")
        self.ckpt, self.task, self.run_settings = ckpt, task, run
        self.deterministic = run.deterministic is not False  # argmax unless --sampled
        self.mode = "deterministic" if self.deterministic else "sampled"
        agent = ckpt.agent
        capacity = parse_max_nodes(max_nodes, task.max_steps)
        if capacity is not None:
            if not agent.use_memory:
                raise ConfigError("--max-nodes: the memory-less agent has no graph memory")
            agent = with_capacity(agent, capacity)
        if stop is not None or stop_threshold is not None:
            agent = with_stop_rule(agent, stop, stop_threshold)
        self.agent = agent
        self.label = f"{ckpt.vis_arch.to_string()} {'memory' if agent.use_memory else 'no memory'} ({ckpt.stage})"

    def run(self, episodes: Sequence[Episode], progress: Callable[[int], None] | None) -> EvalResult:
        from autonav.topological.evaluate import evaluate_topological

        run = self.run_settings
        return evaluate_topological(self.agent, episodes, self.task.env_config(), deterministic=self.deterministic,
                                    workers=run.workers, seed=run.seed, split=run.split, progress=progress)

    def pictures(self, episodes: Sequence[Episode], result: EvalResult, out: Path) -> dict[str, list[str]]:
        from autonav.topological.evaluate import record_graph_episodes
        from autonav.topological.viz import save_graph_pictures

        pictures: list[Path] = []
        maps = self.run_settings.maps
        if maps > 0 and self.agent.use_memory:
            graphs = record_graph_episodes(self.agent, episodes[:maps], self.task.env_config(),
                                           split=self.run_settings.split, deterministic=self.deterministic)
            pictures = save_graph_pictures(graphs, out.with_name(f"{out.stem}_graphs"), self.task.sim,
                                           self.task.success_distance)
        return {"graphs": [str(p) for p in pictures]}

    def fields(self, result: EvalResult) -> dict[str, Any]:
        from autonav.topological.evaluate import node_statistics

        ckpt, agent = self.ckpt, self.agent
        return {"memory": agent.use_memory, "arch_string": ckpt.vis_arch.to_string(),
                "loc_arch_string": ckpt.loc_arch.to_string() if ckpt.loc_arch else None, "stage": ckpt.stage,
                "max_nodes": agent.policy.capacity if agent.use_memory else 0, "threshold": agent.threshold,
                "mode": self.mode, "nodes": node_statistics(result.records), "stop": agent.stop_rule,
                "failures": failure_report(result.records)}

    def console(self, result: EvalResult, num_episodes: int, seconds: float, load: Any) -> tuple[str, list[str]]:
        from autonav.topological.evaluate import node_statistics

        run = self.run_settings
        first = (f"{self.label}: {num_episodes} {run.split} ImageNav episodes, {self.mode} actions, {seconds:.1f} s "
                 f"with {run.workers} workers")
        from autonav.topological.failures import breakdown_lines, failure_breakdown

        nodes = node_statistics(result.records)
        failures = breakdown_lines(failure_breakdown(result.records))
        if not nodes:
            return first, failures
        limit = self.agent.policy.capacity if self.agent.use_memory else 0
        return first, [f"nodes per episode: mean {nodes['mean_nodes']:.1f}, max {nodes['max_nodes']:.0f} "
                       f"(limit {limit}; {nodes['mean_steps']:.0f} steps on average)", *failures]


def with_stop_rule(agent: Any, stop: str | None, threshold: float | None) -> Any:
    """``--stop`` / ``--stop-threshold`` applied to a copy of the agent (the loaded one is left as it is)."""
    import copy

    from autonav.topological.goal_head import STOP_RULES

    if stop is not None and stop not in STOP_RULES:
        raise ConfigError(f"--stop: expected one of {', '.join(STOP_RULES)}, got {stop!r}")
    if threshold is not None and not 0.0 < threshold < 1.0:
        raise ConfigError(f"--stop-threshold: expected a probability in (0, 1), got {threshold!r}")
    if (stop == "goal_head" or threshold is not None) and agent.goal_head is None:
        raise ConfigError("--stop goal_head: this agent has no goal-reached head (trained before it existed, or "
                          "with topological.goal_head.iterations: 0)")
    agent = copy.copy(agent)  # shares the modules; only the rule differs
    if stop is not None:
        agent.stop_rule = stop
    if threshold is not None:
        agent.stop_threshold = float(threshold)
    return agent


def failure_report(records: Sequence[Any]) -> dict[str, Any]:
    """results.json's ``failures``: :func:`~autonav.topological.failures.failure_breakdown` plus each failed
    episode's category (``by_episode``; the sighting columns themselves are in the per-episode rows)."""
    from autonav.topological.failures import failure_breakdown, failure_columns

    report = failure_breakdown(records)
    if report:
        report["by_episode"] = {r.episode_id: c for r, c in zip(records, failure_columns(records)) if c is not None}
    return report


__all__ = ["TopologicalEvaluation", "failure_report", "parse_max_nodes"]
