"""The franky backend against the real franky-control package (no robot needed to build motions).

Everything the backend takes from franky is the installed package's own --
Affine, the motions, ReferenceType, the exceptions -- except ``Robot``, which
needs an arm: a stand-in that exists only as far as the real ``franky.Robot``
does (every attribute it is asked for must be the real class's) and that
checks what it is given the way the real one's signatures say.
"""

from __future__ import annotations

import inspect
import threading
import time

import numpy as np
import pytest

franky = pytest.importorskip(
    "franky", reason="franky-control is not installed here (pip install -e '.[robot]' installs it)")

from hw_daemons.franka.backend import START_JOINTS, ArmError  # noqa: E402
from hw_daemons.franka.franky_backend import FrankyArm  # noqa: E402

REAL = franky.Robot
#: the control-signal bases franky.Robot.move takes (one overload each)
SIGNALS = (franky.BaseCartesianPoseMotion, franky.BaseCartesianVelocityMotion, franky.BaseJointPositionMotion,
           franky.BaseJointVelocityMotion, franky.BaseTorqueMotion)


class CheckedRobot:
    """Stands in for ``franky.Robot``: what it does not have, the stand-in does not have either."""

    def __init__(self, fci_hostname: str):
        object.__setattr__(self, "calls", [("Robot", fci_hostname)])
        object.__setattr__(self, "_pose", franky.Affine([0.45, 0.0, 0.26], [0.0, 0.2588190, 0.0, 0.9659258]))
        object.__setattr__(self, "_until", 0.0)
        object.__setattr__(self, "_factor", 1.0)
        object.__setattr__(self, "_running", None)
        object.__setattr__(self, "motion_s", 0.0)

    def __getattribute__(self, name):
        if not name.startswith("_") and name not in ("calls", "motion_s"):
            assert hasattr(REAL, name), f"franky.Robot has no '{name}'"
        return object.__getattribute__(self, name)

    def __setattr__(self, name, value):
        if name == "motion_s":
            return object.__setattr__(self, name, value)
        static = inspect.getattr_static(REAL, name, None)
        assert isinstance(static, property) and static.fset is not None, f"franky.Robot.{name} is not settable"
        if name == "relative_dynamics_factor":
            franky.RelativeDynamicsFactor(value)           # raises outside (0, 1], as the real setter would
            object.__setattr__(self, "_factor", value)
        self.calls.append(("set", name, value))

    # the members the backend uses, each checked against the real signature
    def recover_from_errors(self):
        self.calls.append(("recover_from_errors",))
        return True

    @property
    def current_cartesian_state(self):
        return franky.CartesianState(franky.RobotPose(self._pose))

    def move(self, motion, asynchronous=False):
        assert "asynchronous: bool" in REAL.move.__doc__
        assert isinstance(motion, SIGNALS), f"franky.Robot.move takes no {type(motion).__name__}"
        running = self._running
        if running is not None and time.monotonic() < self._until:
            # franky: the control signal must not change while the robot is in motion
            assert next(b for b in SIGNALS if isinstance(running, b)) is \
                next(b for b in SIGNALS if isinstance(motion, b)), "control signal changed mid-motion"
        self.calls.append(("move", motion, self._factor, asynchronous))
        object.__setattr__(self, "_running", motion)
        stopping = isinstance(motion, (franky.CartesianStopMotion, franky.JointStopMotion))
        object.__setattr__(self, "_until", time.monotonic() + (0.0 if stopping else self.motion_s))

    def join_motion(self, timeout=None):
        assert "timeout" in REAL.join_motion.__doc__
        left = self._until - time.monotonic()
        if timeout is not None and left > timeout:
            time.sleep(timeout)
            return False
        return True

    def stop(self):
        self.calls.append(("stop",))


@pytest.fixture
def arm(monkeypatch):
    monkeypatch.setattr(franky, "Robot", CheckedRobot)
    a = FrankyArm("172.16.0.2")
    a.connect()
    return a


def test_the_package_has_every_class_and_member_the_backend_uses():
    for name in ("Robot", "Affine", "CartesianMotion", "JointMotion", "CartesianStopMotion", "JointStopMotion",
                 "ReferenceType", "ControlException", "RelativeDynamicsFactor"):
        assert hasattr(franky, name), name
    for name in ("recover_from_errors", "current_cartesian_state", "relative_dynamics_factor", "move",
                 "join_motion", "stop"):
        assert hasattr(REAL, name), name
    assert inspect.getattr_static(REAL, "relative_dynamics_factor").fset is not None
    assert issubclass(franky.ControlException, Exception)


def test_a_translation_is_an_absolute_cartesian_motion_to_the_checked_target(arm):
    robot = arm._robot
    assert robot.calls[:2] == [("Robot", "172.16.0.2"), ("recover_from_errors",)]
    assert arm.pose() == pytest.approx([0.45, 0.0, 0.26])
    assert arm.move_relative(0.04, 0.0, -0.02, speed=0.1) is True
    _, motion, factor, asynchronous = robot.calls[-1]
    assert isinstance(motion, franky.CartesianMotion) and asynchronous and factor == 0.1
    # base frame, not the tilted end effector's: the target SafeArm checked
    assert motion.reference_type == franky.ReferenceType.Absolute
    ee = motion.target.pose.end_effector_pose
    assert ee.translation == pytest.approx([0.49, 0.0, 0.24])
    assert ee.quaternion == pytest.approx(robot._pose.quaternion)       # orientation kept


def test_the_relative_form_the_lab_docs_show_also_constructs():
    # CartesianMotion(Affine([dx, dy, dz]), ReferenceType.Relative): franky moves it in the
    # end-effector frame, which is why the backend sends absolute targets instead
    m = franky.CartesianMotion(franky.Affine([0.0, 0.0, -0.02]), franky.ReferenceType.Relative)
    assert m.reference_type == franky.ReferenceType.Relative
    assert m.target.pose.end_effector_pose.translation == pytest.approx([0.0, 0.0, -0.02])


def test_the_start_is_a_joint_motion_to_the_start_joints(arm):
    assert arm.move_to_start(0.05) is True
    _, motion, factor, _ = arm._robot.calls[-1]
    assert isinstance(motion, franky.JointMotion) and factor == 0.05
    assert motion.target.position == pytest.approx(START_JOINTS)


@pytest.mark.parametrize("kind, stop_class", [("cartesian", "CartesianStopMotion"), ("joint", "JointStopMotion")])
def test_stop_preempts_with_the_stop_motion_of_the_same_control_signal(arm, kind, stop_class):
    arm._robot.motion_s = 5.0
    out = {}
    go = (lambda: arm.move_relative(0.05, 0, 0, 0.1)) if kind == "cartesian" else (lambda: arm.move_to_start(0.1))
    t = threading.Thread(target=lambda: out.setdefault("r", go()))
    t.start()
    while not arm.moving:
        time.sleep(0.001)
    arm.stop()
    t.join(timeout=3)
    assert out["r"] is False
    assert type(arm._robot.calls[-1][1]).__name__ == stop_class
    arm._robot.motion_s = 0.0
    assert arm.move_relative(0.01, 0, 0, 0.1) is True                 # the next motion runs


def test_every_speed_the_limits_allow_is_a_valid_dynamics_factor(arm):
    from hw_daemons.franka.backend import SafetyLimits

    lim = SafetyLimits()
    for speed in (lim.min_speed_factor, 0.1, lim.max_speed_factor, 1.0):
        assert arm.move_relative(0, 0, 0.001, speed) is True
    with pytest.raises(ArmError, match="aborted the motion"):
        arm.move_relative(0, 0, 0.001, 0.0)          # franky itself refuses 0: an ArmError, not a crash


def test_no_robot_at_the_address_is_an_arm_error_not_a_crash():
    # the real Robot, a loopback port nothing listens on: libfranka refuses at once
    a = FrankyArm("127.0.0.1")
    with pytest.raises(ArmError, match="cannot reach the Franka at 127.0.0.1"):
        a.connect()
    assert not a.is_connected
