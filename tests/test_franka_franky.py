"""The franky backend's calls, against a stand-in ``franky`` module (no robot here).

This checks what the backend asks franky to do and how it handles what franky
does (timing, stops, errors); tests/test_franka_franky_real.py checks the same
calls against the real franky-control package.
"""

import sys
import threading
import time
import types

import pytest

from hw_daemons.franka.backend import START_JOINTS, ArmError


def _fake_franky(motion_s=0.0, fail=None):
    m = types.ModuleType("franky")
    log = []

    class ControlException(Exception):
        pass

    class Affine:
        def __init__(self, translation, quaternion=(0.0, 0.0, 0.0, 1.0)):
            self.translation, self.quaternion = list(translation), list(quaternion)

    class ReferenceType:
        Relative, Absolute = "Relative", "Absolute"

    class CartesianMotion:
        def __init__(self, target, reference_type=ReferenceType.Absolute):
            self.target, self.reference_type = target, reference_type

    class JointMotion:
        def __init__(self, target):
            self.target = list(target)

    class CartesianStopMotion:
        pass

    class JointStopMotion:
        pass

    class Robot:
        def __init__(self, host):
            log.append(("Robot", host))
            self.relative_dynamics_factor = 1.0
            self._until = 0.0
            self._pending = None
            pose = Affine([0.45, 0.0, 0.26], [0.0, 0.2588190, 0.0, 0.9659258])
            self.current_cartesian_state = types.SimpleNamespace(
                pose=types.SimpleNamespace(end_effector_pose=pose))

        def recover_from_errors(self):
            log.append(("recover",))

        def move(self, motion, asynchronous=False):
            log.append(("move", motion, self.relative_dynamics_factor, asynchronous))
            if isinstance(motion, (CartesianStopMotion, JointStopMotion)):
                self._until = time.monotonic()
                return
            if fail is not None:
                self._pending = ControlException(fail)
            self._until = time.monotonic() + m.motion_s

        def join_motion(self, timeout=None):
            if self._pending is not None:
                exc, self._pending = self._pending, None
                raise exc
            if timeout is not None and time.monotonic() + timeout < self._until:
                time.sleep(timeout)
                return False
            return True

    for name, obj in dict(ControlException=ControlException, Affine=Affine, ReferenceType=ReferenceType,
                          CartesianMotion=CartesianMotion, JointMotion=JointMotion,
                          CartesianStopMotion=CartesianStopMotion, JointStopMotion=JointStopMotion,
                          Robot=Robot).items():
        setattr(m, name, obj)
    m.log = log
    m.motion_s = motion_s
    return m


@pytest.fixture
def franky(monkeypatch):
    def install(**kw):
        mod = _fake_franky(**kw)
        monkeypatch.setitem(sys.modules, "franky", mod)
        return mod
    return install


def test_relative_move_and_start_joints(franky):
    f = franky()
    from hw_daemons.franka.franky_backend import FrankyArm
    arm = FrankyArm("172.16.0.2")
    arm.connect()
    assert f.log[:2] == [("Robot", "172.16.0.2"), ("recover",)]
    assert arm.move_relative(0.0, 0.0, -0.02, speed=0.1) is True
    _, motion, factor, asynchronous = f.log[-1]
    # an absolute target in the base frame: a relative franky motion would move in the tilted ee frame
    assert isinstance(motion, f.CartesianMotion) and motion.reference_type == f.ReferenceType.Absolute
    assert motion.target.translation == pytest.approx([0.45, 0.0, 0.24]) and factor == 0.1 and asynchronous
    assert motion.target.quaternion == [0.0, 0.2588190, 0.0, 0.9659258]
    assert arm.move_to_start(0.05) is True
    _, motion, factor, _ = f.log[-1]
    assert isinstance(motion, f.JointMotion) and motion.target == list(START_JOINTS) and factor == 0.05
    assert arm.pose() == [0.45, 0.0, 0.26]


def test_stop_preempts_with_a_stop_motion(franky):
    f = franky(motion_s=5.0)
    from hw_daemons.franka.franky_backend import FrankyArm
    arm = FrankyArm("robot")
    arm.connect()
    out = {}
    t = threading.Thread(target=lambda: out.setdefault("r", arm.move_relative(0.1, 0, 0, 0.1)))
    t.start()
    while not arm.moving:
        time.sleep(0.001)
    arm.stop()
    t.join(timeout=2)
    assert out["r"] is False
    assert isinstance(f.log[-1][1], f.CartesianStopMotion)
    f.motion_s = 0.0
    assert arm.move_relative(0.01, 0, 0, 0.1) is True           # the next motion runs


def test_control_exception_becomes_arm_error(franky):
    franky(fail="cartesian_reflex")
    from hw_daemons.franka.franky_backend import FrankyArm
    arm = FrankyArm("robot")
    arm.connect()
    with pytest.raises(ArmError, match="aborted the motion: cartesian_reflex"):
        arm.move_relative(0, 0, -0.01, 0.1)
    assert not arm.moving


def test_missing_franky_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "franky", None)      # import franky -> ImportError
    from hw_daemons.franka.franky_backend import FrankyArm
    with pytest.raises(ArmError, match="franky-control"):
        FrankyArm("robot")
