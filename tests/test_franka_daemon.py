"""The arm daemon over ZeroMQ: limits refuse and nothing moves, bad arguments are named, stop, stream."""

import math
import threading
import time

import pytest

from hw_daemons.commands import CommandClient, CommandFailed
from hw_daemons.config import load_config
from hw_daemons.franka.backend import LimitViolation, SafetyLimits
from hw_daemons.franka.daemon import FrankaDaemon, build
from hw_daemons.franka.sim import SimArm
from hw_daemons.streams import Subscriber
from hw_daemons.world.clock import ManualClock, SimClock
from tests.helpers import free_port


class RecordingWorld:
    def __init__(self, clock):
        self.clock = clock
        self.positions = []

    def set_ee_position(self, x, y, z):
        self.positions.append((x, y, z))


def _start(limits=None, clock=None, **kw):
    world = RecordingWorld(clock or ManualClock())
    arm = SimArm(world=world, start=(0.45, 0.0, 0.26))
    pub, cmd = f"tcp://127.0.0.1:{free_port()}", f"tcp://127.0.0.1:{free_port()}"
    d = FrankaDaemon("franka", pub, cmd, arm, limits=limits or SafetyLimits(), clock=world.clock, **kw)
    d.start()
    return d, CommandClient(cmd, timeout=3.0, retries=1), world, pub


@pytest.fixture
def arm_daemon():
    d, client, world, pub = _start(SafetyLimits(max_step=0.1))
    yield d, client, world, pub
    client.close()
    d.stop()


# ---- the limits themselves

def test_limits_name_the_limit_and_value():
    lim = SafetyLimits()
    with pytest.raises(LimitViolation, match=r"target z = 0.1000 m is below the table floor limits.z_min = 0.108"):
        lim.check_move([0.45, 0, 0.26], [0, 0, -0.16])
    with pytest.raises(LimitViolation, match=r"step of 0.3100 m is longer than limits.max_step = 0.3"):
        lim.check_move([0.45, 0, 0.4], [0, 0, -0.31])
    with pytest.raises(LimitViolation, match=r"target y = 0.3500 m is above limits.y_max = 0.3"):
        lim.check_move([0.45, 0.25, 0.26], [0, 0.1, 0])
    with pytest.raises(LimitViolation, match="above limits.max_speed_factor = 0.2"):
        lim.check_speed(0.5)
    assert lim.check_move([0.45, 0, 0.26], [0.04, 0, -0.02]) == pytest.approx([0.49, 0, 0.24])
    with pytest.raises(ValueError, match="z_min"):
        SafetyLimits(z_min=0.5, z_max=0.4)


def test_limits_from_config_defaults_are_the_originals():
    cfg = load_config(sim=True)
    lim = SafetyLimits.from_config(cfg.section("limits"))
    assert lim.z_min == 0.108 and lim.max_step == 0.3 and lim.max_speed_factor == 0.2


# ---- refusals over the wire: nothing moves

@pytest.mark.parametrize("args, needle", [
    ({"dz": -0.2}, "limits.max_step = 0.1"),                       # lab setting: 0.1 m steps
    ({"dz": -0.08, "dy": 0.0}, None),                               # fine: 0.26 -> 0.18
    ({"dx": 0.09, "speed": 0.5}, "limits.max_speed_factor = 0.2"),
])
def test_moves_outside_limits_are_refused_and_nothing_moves(arm_daemon, args, needle):
    d, client, world, _ = arm_daemon
    before, n_updates = d.backend.pose(), len(world.positions)
    if needle is None:
        client.call("move", **args)
        assert d.backend.pose() != before
        return
    with pytest.raises(CommandFailed) as err:
        client.call("move", **args)
    assert err.value.code == "refused" and needle in err.value.message
    assert d.backend.pose() == before and len(world.positions) == n_updates


def test_table_floor_refused_after_reaching_down(arm_daemon):
    d, client, world, _ = arm_daemon
    client.call("move", dz=-0.1)
    client.call("move", dz=-0.05)                                    # z = 0.11
    before = d.backend.pose()
    with pytest.raises(CommandFailed) as err:
        client.call("move", dz=-0.003)
    assert err.value.code == "refused"
    assert "below the table floor limits.z_min = 0.108" in err.value.message and "z = 0.1070" in err.value.message
    assert d.backend.pose() == before
    assert client.call("status")["health"]["refusals"] == 1


@pytest.mark.parametrize("args, needle", [
    ({"dz": "down"}, "argument 'dz'"),
    ({"dx": True}, "argument 'dx'"),
    ({"dz": -0.01, "height": 0.2}, "unknown argument 'height'"),
    ({"speed": -0.1}, "argument 'speed'"),
    ({"dz": float("nan")}, "argument 'dz'"),
])
def test_bad_move_arguments_are_named(arm_daemon, args, needle):
    d, client, _, _ = arm_daemon
    before = d.backend.pose()
    with pytest.raises(CommandFailed) as err:
        client.call("move", **args)
    assert err.value.code == "bad_argument" and needle in err.value.message
    assert d.backend.pose() == before


def test_move_and_start_pose_results(arm_daemon):
    d, client, _, _ = arm_daemon
    r = client.call("move", dx=0.04, dz=-0.02)
    assert r["completed"] is True and r["stopped"] is False
    assert r["pose"] == pytest.approx([0.49, 0.0, 0.24]) and r["target"] == pytest.approx([0.49, 0.0, 0.24])
    r = client.call("start_pose")
    assert r["pose"] == pytest.approx([0.45, 0.0, 0.26])
    with pytest.raises(CommandFailed) as err:
        client.call("start_pose", speed=0.9)
    assert err.value.code == "refused"


def test_stop_is_immediate_mid_move_and_latches_until_recover():
    # A real-time clock so the move takes real time and the stop lands mid-way.
    d, client, world, _ = _start(SafetyLimits(), clock=SimClock(speed=1.0))
    try:
        out = {}
        t = threading.Thread(target=lambda: out.setdefault("r", client.call("move", dz=-0.1, timeout=10)))
        t.start()
        while not d.backend.moving:
            time.sleep(0.005)
        time.sleep(0.2)
        with CommandClient(d.cmd_endpoint, timeout=2.0, retries=1) as other:
            stop = other.call("stop")
            assert stop["state"] == "stopped"
            t.join(timeout=3)
            assert out["r"]["completed"] is False and out["r"]["stopped"] is True
            z = d.backend.pose()[2]
            assert 0.16 < z < 0.26
            with pytest.raises(CommandFailed) as err:
                other.call("move", dz=0.01)
            assert err.value.code == "refused" and "recover" in err.value.message
            assert d.backend.pose()[2] == z
            assert other.call("recover")["state"] == "idle"
            assert other.call("move", dz=0.01)["completed"] is True
    finally:
        client.close()
        d.stop()


def test_arm_stream_carries_pose_and_state():
    d, client, world, pub = _start(SafetyLimits(), clock=SimClock(speed=1.0))
    try:
        with Subscriber(pub, ["arm"]) as sub:
            msgs = [sub.recv(timeout=3.0) for _ in range(5)]
        assert all(m is not None for m in msgs)
        assert [m.seq for m in msgs] == list(range(msgs[0].seq, msgs[0].seq + 5))
        f = msgs[-1].fields
        assert f["pose"] == pytest.approx([0.45, 0.0, 0.26]) and f["moving"] is False
        assert f["state"] == "idle" and f["last_error"] is None
    finally:
        client.close()
        d.stop()


class SteppedSimClock(ManualClock):
    """A manual clock that claims a speed, as a SimClock running 10x faster than real time."""

    speed = 10.0


@pytest.mark.parametrize("publish_hz", [50.0, 100.0])
def test_arm_stream_rate_holds_in_simulated_time(publish_hz):
    clock = SteppedSimClock()
    d = FrankaDaemon("franka", "tcp://127.0.0.1:1", "tcp://127.0.0.1:2", SimArm(clock=clock),
                     clock=clock, publish_hz=publish_hz)
    d.backend.connect()
    sent = []
    d.publish = lambda fields=None, **kw: sent.append((clock.now(), fields))
    for _ in range(3000):                    # 3 simulated seconds in 1 ms polls
        d.poll()
        clock.advance(0.001)
    assert len(sent) / 3.0 == pytest.approx(publish_hz, rel=0.02)
    gaps = [b[0] - a[0] for a, b in zip(sent, sent[1:])]
    assert max(gaps) <= 1.0 / publish_hz + 0.0011
    assert set(sent[-1][1]) == {"pose", "moving", "state", "last_error"}


def test_reflex_is_a_device_error_then_recover(arm_daemon):
    d, client, _, _ = arm_daemon
    d.backend.inject_reflex(after_m=0.005)
    with pytest.raises(CommandFailed) as err:
        client.call("move", dz=-0.02)
    assert err.value.code == "device_error" and "reflex" in err.value.message
    assert client.call("status")["arm"]["state"] == "error"
    with pytest.raises(CommandFailed, match="recover"):
        client.call("move", dz=-0.01)
    client.call("recover")
    assert client.call("move", dz=-0.01)["completed"] is True


def test_build_from_config_sim_and_missing_franky():
    cfg = load_config(sim=True)
    d = build(cfg, world=None)
    assert isinstance(d.backend, SimArm) and d.limits.z_min == 0.108
    real = load_config()
    try:
        import franky  # noqa: F401
    except ImportError:
        from hw_daemons.daemon import DeviceError
        with pytest.raises(DeviceError, match="franky-control"):
            build(real)


# ---- limits sane before anything moves (issue 9, item 4)

@pytest.mark.parametrize("kw, needle", [
    ({"z_min": -math.inf}, "limits.z_min = -inf must be a finite number"),
    ({"x_max": math.nan}, "limits.x_max = nan must be a finite number"),
    ({"max_step": math.inf}, "limits.max_step = inf"),
    ({"y_min": 0.3, "y_max": 0.3}, "limits.y_min = 0.3 must be below limits.y_max"),
    ({"min_speed_factor": 0.0}, "limits.min_speed_factor"),
    ({"min_speed_factor": 0.3}, "limits.min_speed_factor = 0.3"),
    ({"max_move_s": 0.0}, "limits.max_move_s"),
])
def test_degenerate_limits_are_refused_with_the_key(kw, needle):
    with pytest.raises(ValueError) as err:
        SafetyLimits(**kw)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_an_unknown_pose_refuses_every_move():
    lim = SafetyLimits()
    for pose in ([math.nan, 0.0, 0.26], [0.45, 0.0, math.inf]):
        with pytest.raises(LimitViolation, match="is unknown"):
            lim.check_move(pose, [0.0, 0.0, -0.01])
    d, client, world, _ = _start()
    try:
        d.backend._pose = [0.45, math.nan, 0.26]          # a pose reading gone bad
        for cmd, args in (("move", {"dz": -0.01}), ("start_pose", {})):
            with pytest.raises(CommandFailed) as err:
                client.call(cmd, **args)
            assert err.value.code == "refused" and "unknown" in err.value.message
    finally:
        client.close()
        d.stop()


def test_a_speed_below_the_minimum_is_refused_at_once(arm_daemon):
    d, client, world, _ = arm_daemon
    before = d.backend.pose()
    t0 = time.monotonic()
    with pytest.raises(CommandFailed) as err:
        client.call("move", dz=-0.01, speed=1e-300)
    assert err.value.code == "refused" and "limits.min_speed_factor = 0.02" in err.value.message
    assert time.monotonic() - t0 < 2.5 and d.backend.pose() == before
    assert client.call("move", dz=-0.01)["completed"] is True       # the arm was never busy


def test_a_move_longer_than_max_move_s_is_stopped_and_reported():
    # 0.1 m at the slowest factor takes ~6.9 s of simulated time (1.7 s real); the limit is 1 s
    d, client, world, _ = _start(SafetyLimits(max_move_s=1.0), clock=SimClock(speed=4.0))
    try:
        z0 = d.backend.pose()[2]
        with pytest.raises(CommandFailed) as err:
            client.call("move", dz=-0.1, speed=0.02, timeout=10)
        assert err.value.code == "device_error" and "longer than limits.max_move_s = 1 s" in err.value.message
        z = d.backend.pose()[2]
        assert z0 - 0.1 < z < z0 and not d.backend.moving
        st = client.call("status")["arm"]
        assert st["state"] == "error" and "max_move_s" in st["last_error"]
        with pytest.raises(CommandFailed) as err:
            client.call("move", dz=0.01)
        assert err.value.code == "refused" and "recover" in err.value.message
        client.call("recover")
        assert client.call("move", dz=0.01, speed=0.2)["completed"] is True
    finally:
        client.close()
        d.stop()


def test_a_start_pose_outside_the_box_is_refused_before_anything_moves():
    arm = SimArm(start=(0.45, 0.0, 0.05))                  # below the table floor
    with pytest.raises(ValueError, match=r"start pose \(sim.start\) z = 0.0500 m is below the table floor"):
        FrankaDaemon("franka", "tcp://127.0.0.1:1", "tcp://127.0.0.1:2", arm)


def test_a_real_start_pose_outside_the_box_puts_the_arm_in_error():
    # franky's start is a joint target: where it puts the end effector is checked on arrival
    from hw_daemons.franka.backend import ArmBackend, ArmError
    from hw_daemons.franka.safe_arm import SafeArm

    class Arm(ArmBackend):
        description, is_connected, moving = "test arm", True, False
        _p = [0.45, 0.0, 0.26]

        def connect(self): ...
        def disconnect(self): ...
        def stop(self): ...
        def recover(self): ...
        def pose(self): return list(self._p)
        def move_relative(self, dx, dy, dz, speed, halt=None): return True

        def move_to_start(self, speed, halt=None):
            self._p = [0.45, 0.0, 0.07]
            return True

    safe = SafeArm(Arm(), SafetyLimits())
    with pytest.raises(ArmError, match="start joints .* below the table floor"):
        safe.move_to_start()
    assert safe.state == "error"
    with pytest.raises(LimitViolation, match="in error"):
        safe.move_relative(0, 0, 0.01)
