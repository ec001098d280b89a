"""The real Franka Panda through ``franky-control`` (imports as ``franky``).

Built against franky-control 2.0 (the suite checks every call below against the
installed package: tests/test_franka_franky_real.py). There is no robot (and no
real-time kernel) on the build machines, so what runs on the robot itself is
not tested here. It is kept to the few franky calls the lab's protocol needs:
Cartesian translations, one joint motion to the start joints, stop, recover,
and the end-effector pose. ``franky`` is imported only when this backend is
built, so the rest of Singulate runs without it.

A franky motion with ``ReferenceType.Relative`` is relative to the current
*end-effector* frame, which the 30 degree tilt rotates against the base frame
the safety limits are written in. So a translation is sent as an absolute
target: the current position plus the (base frame) step, the current
orientation kept -- exactly the target ``SafeArm`` checked.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence

from .backend import START_JOINTS, ArmBackend, ArmError


def import_franky():
    """The ``franky`` module, or an :class:`ArmError` saying how to get it."""
    try:
        import franky
    except ImportError as exc:
        raise ArmError(
            "backend 'franky' needs the franky-control package "
            "(pip install 'singulate[robot]' or pip install franky-control; "
            f"it needs libfranka and a real-time kernel): {exc}") from exc
    return franky


class FrankyArm(ArmBackend):
    """A Franka Panda driven by franky.

    Parameters
    ----------
    host : str
        The arm's FCI address.
    start_joints : sequence of 7 floats
        Joint angles (rad) of the start pose (the original's 30 degree tilt).
    poll_s : float
        How often a running motion checks for a stop request.
    """

    def __init__(self, host: str, start_joints: Sequence[float] = START_JOINTS, poll_s: float = 0.01) -> None:
        if len(start_joints) != 7:
            raise ValueError(f"start_joints needs 7 angles, got {len(start_joints)}")
        self.host = host
        self.start_joints = [float(q) for q in start_joints]
        self.poll_s = poll_s
        self._franky = import_franky()
        self._robot = None
        self._stop = threading.Event()
        self._moving = False
        self._kind = "Cartesian"

    @property
    def description(self) -> str:
        return f"Franka Panda at {self.host} (franky)"

    @property
    def is_connected(self) -> bool:
        return self._robot is not None

    def connect(self) -> None:
        try:
            self._robot = self._franky.Robot(self.host)
            self._robot.recover_from_errors()
        except Exception as exc:  # franky raises several types (network, libfranka)
            self._robot = None
            raise ArmError(f"cannot reach the Franka at {self.host}: {exc}") from exc

    def disconnect(self) -> None:
        if self._robot is not None:
            self.stop()
        self._robot = None

    @property
    def moving(self) -> bool:
        return self._moving

    def _end_effector(self):
        robot = self._need_robot()
        try:
            return robot.current_cartesian_state.pose.end_effector_pose
        except Exception as exc:
            raise ArmError(f"reading the Franka's pose at {self.host} failed: {exc}") from exc

    def pose(self) -> list[float]:
        return [float(v) for v in self._end_effector().translation]

    def _need_robot(self):
        if self._robot is None:
            raise ArmError(f"the Franka at {self.host} is not connected")
        return self._robot

    def _run(self, motion, speed: float, kind: str, halt: threading.Event | None) -> bool:
        robot = self._need_robot()
        if halt is not None and halt.is_set():
            return False
        self._stop.clear()   # a stop halts the motion it lands in, not the next one
        self._kind = kind
        self._moving = True
        try:
            robot.relative_dynamics_factor = speed
            robot.move(motion, asynchronous=True)
            # Wait in short slices so a stop request can preempt the motion.
            while not robot.join_motion(self.poll_s):
                if halt is not None and halt.is_set() and not self._stop.is_set():
                    self.stop()
                if self._stop.is_set():
                    robot.join_motion(2.0)
                    return False
            return not self._stop.is_set()
        except ArmError:
            raise
        except Exception as exc:   # ControlException (a reflex), NetworkException, CommandException, ...
            raise ArmError(f"the Franka aborted the motion: {exc}") from exc
        finally:
            self._moving = False

    def cartesian_motion(self, dx: float, dy: float, dz: float):
        """The franky motion for a translation by (dx, dy, dz) m in the base frame."""
        f = self._franky
        ee = self._end_effector()
        target = [float(p) + float(d) for p, d in zip(ee.translation, (dx, dy, dz))]
        return f.CartesianMotion(f.Affine(target, ee.quaternion), f.ReferenceType.Absolute)

    def move_relative(self, dx: float, dy: float, dz: float, speed: float,
                      halt: threading.Event | None = None) -> bool:
        return self._run(self.cartesian_motion(dx, dy, dz), speed, "Cartesian", halt)

    def move_to_start(self, speed: float, halt: threading.Event | None = None) -> bool:
        return self._run(self._franky.JointMotion(self.start_joints), speed, "Joint", halt)

    def stop(self) -> None:
        self._stop.set()
        robot = self._robot
        if robot is None:
            return
        f = self._franky
        try:
            # Preempting with a stop motion of the same kind (the same control
            # signal, as franky requires) brakes along the path; older franky
            # versions only have Robot.stop().
            stop_motion = getattr(f, f"{self._kind}StopMotion", None)
            if stop_motion is not None:
                robot.move(stop_motion(), asynchronous=True)
            else:
                robot.stop()
        except Exception as exc:
            raise ArmError(f"stopping the Franka at {self.host} failed: {exc}") from exc

    def recover(self) -> None:
        robot = self._need_robot()
        try:
            robot.recover_from_errors()
        except Exception as exc:
            raise ArmError(f"the Franka at {self.host} did not recover: {exc}") from exc
