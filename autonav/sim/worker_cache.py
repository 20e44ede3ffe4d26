"""One simulator per process, kept across jobs of the same scene: for parallel data collection workers.

Frame, triplet and demonstration collectors hand whole shards to worker processes; consecutive shards of
one scene reuse the built scene (occupancy grid, geodesics, PyBullet renderer) instead of rebuilding it.
"""

from __future__ import annotations

from typing import Any

from autonav.sim.simulator import SimConfig, Simulator

_WORKER_SIM: tuple[int, Simulator] | None = None


def worker_simulator(scene: int, sim_config: dict[str, Any]) -> Simulator:
    """The process's simulator of ``scene`` (``SimConfig`` fields as plain data), rebuilt only on a new scene."""
    global _WORKER_SIM
    if _WORKER_SIM is not None and _WORKER_SIM[0] == scene:
        return _WORKER_SIM[1]
    close_worker_simulator()
    sim = Simulator(scene, SimConfig(**sim_config))
    _WORKER_SIM = (scene, sim)
    return sim


def close_worker_simulator() -> None:
    """Release the process's simulator (in-process collection calls this when it is done)."""
    global _WORKER_SIM
    if _WORKER_SIM is not None:
        _WORKER_SIM[1].close()
        _WORKER_SIM = None


__all__ = ["close_worker_simulator", "worker_simulator"]
