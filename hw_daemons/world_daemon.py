"""The simulator-only daemon: the operator's hands and the judge's eyes.

On the real robot a person re-lays the cloth and looks at what was grasped;
in the simulated lab this daemon does both, for demos, tests and automatic
judging. It exists only when the daemons run with simulated devices.
"""

from __future__ import annotations

from .daemon import CommandError, Daemon, command
from . import protocol as P


class WorldDaemon(Daemon):
    topic = "world"

    def __init__(self, world, pub_endpoint: str, cmd_endpoint: str):
        super().__init__("world", pub_endpoint, cmd_endpoint, clock=world.clock, device="simulated world")
        self.world = world

    def status(self) -> dict:
        return {"sim_time": round(self.world.clock.now(), 3),
                "speed": getattr(self.world.clock, "speed", None),
                "cloth": getattr(self.world, "cloth", None)}

    @command
    def cmd_reset_stack(self, cloth: str | None = None) -> dict:
        """The operator sets the cloth (optionally another cloth type)."""
        try:
            self.world.reset_stack(cloth)
        except (KeyError, ValueError) as exc:
            raise CommandError(P.BAD_ARGUMENT, f"reset_stack: {exc}") from None
        return {"cloth": getattr(self.world, "cloth", cloth)}

    @command(immediate=True)
    def cmd_ground_truth(self) -> dict:
        """What is really between the fingers (simulator only)."""
        return self.world.ground_truth()


def build(config, world) -> WorldDaemon:
    return WorldDaemon(world, config["daemons.world.pub"], config["daemons.world.cmd"])
