"""The simulated lab: one cloth stack, one arm position, one gripper, one skin contact.

Shared by the simulated backends (arm, gripper, ReSkin) in the daemons'
process, or driven in-process with a ``ManualClock`` for fast studies. All
public methods hold one lock: several daemon threads call them.
"""

from __future__ import annotations

import threading

import numpy as np

from .clock import ManualClock, SimClock
from .cloth import get_cloth
from .grasp import Pinch, decide_pinch, decide_slip
from .stack import Stack, lay_stack
from .tactile import GraspContact, TactileModel

#: The stack's edge is this far (m, +x) from the start pose: the slide crosses it.
EDGE_OFFSET_M = 0.01
#: Rise (m) above the closing height, while closed, that counts as the final lift.
FINAL_LIFT_RISE_M = 0.01
DEFAULT_START = (0.45, 0.0, 0.26)


class World:
    """The simulated cloth world.

    Parameters
    ----------
    seed : int
        Seeds three independent streams: stack layout, grasp outcomes and
        tactile patterns. Same seed and same calls give the same results.
    cloth : str
        Cloth of the first stack (``gray_towel``, ``white_towel``, ``patterned_cloth``).
    clock : SimClock or ManualClock, optional
        The simulated time base; ``SimClock(1.0)`` by default.
    n_layers : int
        Layers in the stack (>= 3; 4 by default, so at most 3 can be pinched).
    start : (x, y, z)
        The arm's start pose (m), the config's ``[sim] start``; the stack's
        edge is ``EDGE_OFFSET_M`` in front of it along +x.
    """

    def __init__(self, seed: int = 0, cloth: str = "gray_towel", clock=None,
                 n_layers: int = 4, start=DEFAULT_START):
        self.clock = clock if clock is not None else SimClock(1.0)
        self.seed = int(seed)
        ss = np.random.SeedSequence(self.seed)
        self._rng_stack, self._rng_grasp, self._rng_tactile = (
            np.random.Generator(np.random.PCG64(s)) for s in ss.spawn(3))
        self._lock = threading.RLock()
        self._tactile = TactileModel()
        self.n_layers = int(n_layers)
        self.start = tuple(float(v) for v in start)
        if len(self.start) != 3 or not np.isfinite(self.start).all():
            raise ValueError(f"sim.start = {list(start)} must be 3 finite numbers (m)")
        self.edge_x = self.start[0] + EDGE_OFFSET_M
        self._ee = np.array(self.start, dtype=float)
        self._entry_z: float | None = None     # fingertip z where it crossed the edge
        self._closed = False
        self._close_z: float | None = None
        self._lift_decided = False
        self._pinch: Pinch | None = None
        self._grasped: Stack | None = None      # the stack the last close pinched
        self._held = 0
        self._slipped = False
        self._contact: GraspContact | None = None
        self._grasps = 0
        self.stack: Stack = lay_stack(get_cloth(cloth), self.n_layers, self._rng_stack)

    # -- what the simulated devices report ---------------------------------
    def set_ee_position(self, x: float, y: float, z: float) -> None:
        """The arm's end-effector (fingertip) position (m), reported as it moves.

        Crossing the stack's edge (+x) with the gripper open records the
        entry height; moving back out of the stack forgets it. Rising by
        ``FINAL_LIFT_RISE_M`` while closed is the final lift: slip is decided then.
        """
        new = np.array([x, y, z], dtype=float)
        if not np.all(np.isfinite(new)):
            raise ValueError(f"World.set_ee_position: non-finite position {new.tolist()}")
        with self._lock:
            old, self._ee = self._ee, new
            if not self._closed:
                if old[0] < self.edge_x <= new[0]:
                    a = (self.edge_x - old[0]) / (new[0] - old[0])
                    self._entry_z = float(old[2] + a * (new[2] - old[2]))
                elif new[0] < self.edge_x:
                    self._entry_z = None
            elif (not self._lift_decided and self._close_z is not None
                  and new[2] > self._close_z + FINAL_LIFT_RISE_M):
                self._final_lift()

    def set_gripper_closed(self, closed: bool) -> None:
        """The gripper closed (decides what is pinched) or opened (lets go)."""
        closed = bool(closed)
        with self._lock:
            if closed == self._closed:
                return
            self._closed = closed
            if closed:
                entry = self._entry_z if self._ee[0] >= self.edge_x else None
                self._pinch = decide_pinch(self.stack, entry, self._rng_grasp)
                self._grasped = self.stack
                self._held = self._pinch.layers
                self._slipped = False
                self._lift_decided = False
                self._close_z = float(self._ee[2])
                self._grasps += 1
                self._contact = self._draw_contact(self._pinch.dragged)
            else:
                # letting go of two or more layers leaves this laying of the stack
                # changed (not a stack the operator has re-laid meanwhile)
                if self._pinch is not None and self._pinch.layers >= 2 and self._grasped is self.stack:
                    self.stack = self.stack.released()
                self._contact = None
                self._close_z = None

    def _final_lift(self) -> None:
        self._lift_decided = True
        held = decide_slip(self.stack.cloth, self._held, self._rng_grasp)
        if held != self._held:
            self._held, self._slipped = held, True
            self._contact = self._draw_contact()   # what is left presses differently

    def _draw_contact(self, dragged: float = 0.0) -> GraspContact:
        return self._tactile.draw(self.stack.cloth, self._held, self.clock.now(), self._rng_tactile,
                                  dragged=dragged)

    # -- what the simulated skin reads -----------------------------------------
    def tactile_delta(self) -> np.ndarray:
        """ΔB (15,) float64 µT the current pinch adds to the ReSkin's channels; 0 when open."""
        with self._lock:
            if not self._closed or self._contact is None:
                return np.zeros(15)
            return self._contact.delta(self.clock.now())

    # -- the operator and the judge ---------------------------------------------
    def reset_stack(self, cloth: str | None = None) -> None:
        """The operator sets the cloth: re-lay the stack (same cloth if None)."""
        with self._lock:
            c = get_cloth(cloth) if cloth is not None else self.stack.cloth
            self.stack = lay_stack(c, self.n_layers, self._rng_stack)

    def ground_truth(self) -> dict:
        """What really happened (simulator-only), for auto-judging.

        ``layers_pinched`` / ``layers_held`` / ``slipped`` describe the most
        recent grasp and are kept after the gripper opens, until the next
        close (None before the first); ``holding`` is what is between the
        fingers right now (0 when open).
        """
        with self._lock:
            p = self._pinch
            return {
                "cloth": self.stack.cloth.name,
                "gripper_closed": self._closed,
                "holding": self._held if self._closed else 0,
                "layers_pinched": None if p is None else p.layers,
                "layers_held": None if p is None else self._held,
                "slipped": self._slipped,
                "crumpled": None if p is None else p.crumpled,
                "dragged": None if p is None else p.dragged,
                "entry_height_m": None if p is None or np.isnan(p.entry_z) else p.entry_z,
                "grasps": self._grasps,
                "ee_position": [float(v) for v in self._ee],
                "stack": self.stack.describe(),
            }
