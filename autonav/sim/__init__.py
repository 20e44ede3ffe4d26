"""The embedded world: procedural scenes, occupancy, geodesics, a kinematic agent, a PyBullet renderer.

No gymnasium and no torch here; :mod:`autonav.envs` builds the tasks on top. See ``docs/interfaces.md``.
"""

from autonav.sim.agent import Action, AgentState
from autonav.sim.renderer import Frame
from autonav.sim.scene import SceneSpec, generate_scene
from autonav.sim.simulator import SimConfig, Simulator

__all__ = ["Action", "AgentState", "Frame", "SceneSpec", "SimConfig", "Simulator", "generate_scene"]
