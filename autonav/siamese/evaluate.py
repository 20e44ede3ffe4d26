"""`autonav eval` of a siamese-reward agent: its DQN playing ImageNav epsilon-greedy, maps of the first episodes.

The task (ImageNav without STOP, success inside the radius, the step limit, the sensors) comes from the
agent's ``agent.pt``; the command supplies the episodes (generated ones are the task's ``easy`` band; the
1-3 m episodes of training and of the benchmark load with ``--episodes-file``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from autonav.envs.task import TaskSpec
from autonav.evaluation import EvalResult, EvalRun, evaluate
from autonav.siamese.agent import SiameseAgent


class SiameseEvaluation:
    """The agent set up for `autonav eval` (an :class:`~autonav.evaluation.Evaluation`)."""

    def __init__(self, agent: SiameseAgent, task: TaskSpec, run: EvalRun, epsilon: float | None = None) -> None:
        self.agent, self.task, self.run_settings = agent, task, run
        self.epsilon = agent.epsilon if epsilon is None else float(epsilon)
        self.mode = "deterministic" if self.epsilon == 0.0 else "sampled"
        self.label = f"siamese-reward DQN ({agent.reward.get('mode', 'learned')} reward)"

    def run(self, episodes: Sequence[Any], progress: Callable[[int], None] | None) -> EvalResult:
        policy = self.agent.policy(self.epsilon, self.run_settings.seed)
        return evaluate(policy, episodes, "imagenav", self.task.env_config(), split=self.run_settings.split,
                        num_workers=self.run_settings.workers, record_trajectories=self.run_settings.maps > 0,
                        progress=progress)

    def pictures(self, episodes: Sequence[Any], result: EvalResult, out: Path) -> dict[str, list[str]]:
        from autonav.retrain.plots import save_trajectory_maps

        maps = save_trajectory_maps(episodes, result.records, result.trajectories or {}, self.task.sim,
                                    out.with_name(f"{out.stem}_maps"), self.run_settings.maps,
                                    self.task.success_distance)
        return {"maps": [str(p) for p in maps]}

    def fields(self, result: EvalResult) -> dict[str, Any]:
        return {"reward": self.agent.reward, "stage": self.agent.stage, "mode": self.mode, "epsilon": self.epsilon,
                "q_backbone": self.agent.q_spec["backbone"],
                "scnn_backbone": (self.agent.scnn_spec or {}).get("backbone")}

    def console(self, result: EvalResult, num_episodes: int, seconds: float, load: Any) -> tuple[str, list[str]]:
        run = self.run_settings
        return (f"{self.label} after {self.agent.stage}: {num_episodes} {run.split} episodes, epsilon "
                f"{self.epsilon:g}, {seconds:.1f} s with {run.workers} workers (load average {load})"), []


__all__ = ["SiameseEvaluation"]
