"""A small LRU of built scenes, so environments reuse simulators instead of rebuilding scenes.

Building a scene (geometry, PyBullet bodies, occupancy grid) costs far more than an episode's first
step, and each :class:`~autonav.sim.simulator.Simulator` holds a PyBullet client plus cached distance
fields, so only ``max_alive`` are kept per environment; the least recently used one is closed.
"""

from __future__ import annotations

from collections import OrderedDict

from autonav.sim.simulator import SimConfig, Simulator


class SimulatorCache:
    """``get(scene_seed)`` returns a live simulator for the scene, building it on first use."""

    def __init__(self, config: SimConfig, max_alive: int = 2) -> None:
        if max_alive < 1:
            raise ValueError(f"max_alive must be >= 1, got {max_alive}")
        self.config = config
        self.max_alive = max_alive
        self._sims: OrderedDict[int, Simulator] = OrderedDict()
        self.builds = 0
        """Number of scenes built so far (a cheap counter the benchmark and tests read)."""

    def get(self, scene_seed: int) -> Simulator:
        sim = self._sims.get(scene_seed)
        if sim is not None:
            self._sims.move_to_end(scene_seed)
            return sim
        while len(self._sims) >= self.max_alive:
            _, oldest = self._sims.popitem(last=False)
            oldest.close()
        sim = Simulator(scene_seed, self.config)
        self.builds += 1
        self._sims[scene_seed] = sim
        return sim

    def __len__(self) -> int:
        return len(self._sims)

    def close(self) -> None:
        while self._sims:
            _, sim = self._sims.popitem()
            sim.close()
