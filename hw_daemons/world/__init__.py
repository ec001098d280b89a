"""The simulated cloth world shared by the simulated arm, gripper and ReSkin.

See docs/architecture.md ("The simulated world") and docs/simulator.md.
"""

from .clock import ManualClock, SimClock
from .cloth import CLOTHS, Cloth, get_cloth
from .world import World

__all__ = ["World", "SimClock", "ManualClock", "Cloth", "CLOTHS", "get_cloth"]
