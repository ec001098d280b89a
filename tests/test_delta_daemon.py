"""The gripper daemon over ZeroMQ: commands, the gripper stream, errors that keep it up."""

import pytest

from hw_daemons.commands import CommandClient, CommandFailed
from hw_daemons.delta.daemon import DeltaDaemon
from hw_daemons.delta.driver import DeltaSerial
from hw_daemons.delta.kinematics import close_fingertips, inverse
from hw_daemons.delta.sim import SimDelta
from hw_daemons.streams import Subscriber
from hw_daemons.world.clock import ManualClock
from tests.helpers import free_port
from tests.mocks.fake_delta import FakeDeltaFirmware


class RecordingWorld:
    """Stands in for the simulated world: records what the gripper tells it."""

    def __init__(self):
        self.clock = ManualClock()
        self.closed_calls = []

    def set_gripper_closed(self, closed):
        self.closed_calls.append((closed, self.clock.now()))


def _endpoints():
    return f"tcp://127.0.0.1:{free_port()}", f"tcp://127.0.0.1:{free_port()}"


@pytest.fixture
def sim_daemon():
    world = RecordingWorld()
    pub, cmd = _endpoints()
    d = DeltaDaemon("delta", pub, cmd, SimDelta(world=world), clock=world.clock)
    d.start()
    client = CommandClient(cmd, timeout=2.0, retries=1)
    yield d, client, world, pub
    client.close()
    d.stop()


def test_close_and_open_tell_the_world_in_sim_time(sim_daemon):
    d, client, world, _ = sim_daemon
    t0 = world.clock.now()
    r = client.call("close")
    assert r["state"] == "closed"
    assert r["strokes"] == pytest.approx(inverse(close_fingertips()))
    assert r["fingertips"] == pytest.approx(close_fingertips(), abs=1e-6)
    closed, t_closed = world.closed_calls[-1]
    assert closed is True and 0.3 <= t_closed - t0 <= 0.5   # a real close's duration, on the world's clock
    assert client.call("open")["state"] == "open"
    assert world.closed_calls[-1][0] is False


def test_gripper_stream_carries_state_strokes_fingertips(sim_daemon):
    d, client, world, pub = sim_daemon
    with Subscriber(pub, ["gripper"]) as sub:
        first = sub.recv(timeout=3.0)
        assert first is not None
        client.call("close")
        seen = set()
        for _ in range(200):
            msg = sub.recv(timeout=2.0)
            assert msg is not None
            seen.add(msg.fields["state"])
            if msg.fields["state"] == "closed":
                break
    assert "closed" in seen
    f = msg.fields
    assert set(f) >= {"state", "strokes", "fingertips", "last_error"}
    assert len(f["strokes"]) == 6 and len(f["fingertips"]) == 6 and f["last_error"] is None


@pytest.mark.parametrize("args, needle", [
    ({}, "missing argument 'fingertips'"),
    ({"fingertips": [0, 0, 3, 0, 0, 3], "speed": 1}, "unknown argument 'speed'"),
    ({"fingertips": "open"}, "argument 'fingertips'"),
    ({"fingertips": [0, 0, 3]}, "argument 'fingertips' needs 6"),
    ({"fingertips": [0, 0, 3, 0, "x", 3]}, "argument 'fingertips'"),
    ({"fingertips": [0, 0, 3, 0, float("nan"), 3]}, "argument 'fingertips': finger 1"),
])
def test_bad_move_arguments_are_named(sim_daemon, args, needle):
    _, client, _, _ = sim_daemon
    with pytest.raises(CommandFailed) as err:
        client.call("move", **args)
    assert err.value.code == "bad_argument" and needle in err.value.message


def test_move_to_fingertips_and_status(sim_daemon):
    d, client, _, _ = sim_daemon
    tips = [0.5, 0.2, 3.5, -0.5, -0.2, 3.5]
    r = client.call("move", fingertips=tips)
    assert r["fingertips"] == pytest.approx(tips, abs=1e-5) and r["state"] == "closed"
    s = client.call("status")
    assert s["gripper"]["state"] == "closed" and s["health"]["acks"] >= 2


def test_silent_real_gripper_is_a_device_error_and_daemon_stays_up():
    with FakeDeltaFirmware() as fake:
        pub, cmd = _endpoints()
        driver = DeltaSerial(fake.port, ack_timeout_s=5.0, reset_wait_s=0.01)
        d = DeltaDaemon("delta", pub, cmd, driver)
        d.start()
        driver.ack_timeout_s = 0.3
        try:
            with CommandClient(cmd, timeout=3.0, retries=1) as client:
                assert d.gripper_state == "open"          # opened on start, acknowledged
                fake.mode = "silent"
                with pytest.raises(CommandFailed) as err:
                    client.call("close")
                assert err.value.code == "device_error"
                assert fake.port in err.value.message and "acknowledgement" in err.value.message
                status = client.call("status")
                assert status["gripper"]["state"] == "error"
                assert "acknowledgement" in status["last_error"]
                assert status["health"]["timeouts"] == 1
                fake.mode = "garbage"
                driver.ack_timeout_s = 1.0
                with pytest.raises(CommandFailed, match="other bytes"):
                    client.call("close")
                fake.mode = "ok"
                driver.ack_timeout_s = 5.0
                assert client.call("close")["state"] == "closed"   # still up, and recovers
                assert client.call("status")["gripper"]["last_error"] is None
        finally:
            d.stop()


def test_unplugged_gripper_reconnects_on_next_command():
    fake = FakeDeltaFirmware()
    pub, cmd = _endpoints()
    d = DeltaDaemon("delta", pub, cmd, DeltaSerial(fake.port, ack_timeout_s=5.0, reset_wait_s=0.01))
    d.start()
    try:
        with CommandClient(cmd, timeout=3.0, retries=1) as client:
            fake.unplug()
            with pytest.raises(CommandFailed) as err:
                client.call("close")
            assert err.value.code == "device_error"
            status = client.call("status")
            assert not status["health"]["connected"] and status["state"] == "device_gone"
            with pytest.raises(CommandFailed, match="cannot open"):
                client.call("close")                  # the port is still gone: named, not a crash
    finally:
        d.stop()


def test_build_from_config_sim_and_serial():
    from hw_daemons.config import load_config
    from hw_daemons.delta.daemon import build

    d = build(load_config(sim=True), world=None)
    assert isinstance(d.backend, SimDelta) and d.push_cm == 1.7 and d.topic == "gripper"
    cfg = load_config()
    cfg.set("daemons.delta.ack_timeout_s", 0.5)
    d = build(cfg)
    assert isinstance(d.backend, DeltaSerial)
    assert d.backend.baudrate == 57600 and d.backend.ack_timeout_s == 0.5
    assert d.backend.port == cfg["daemons.delta.port"]


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_strokes_are_refused_by_the_sim_and_the_kinematics(bad):
    from hw_daemons.delta.kinematics import KinematicsError, forward, inverse, open_fingertips
    from hw_daemons.delta.protocol import DeltaProtocolError
    from hw_daemons.delta.sim import SimDelta

    strokes = inverse(open_fingertips())
    strokes[4] = bad
    sim = SimDelta()
    sim.connect()
    before = list(sim.strokes)
    with pytest.raises(DeltaProtocolError, match="stroke 4 .* not finite"):
        sim.send_strokes(strokes)
    assert sim.strokes == before and sim.acks == 0
    with pytest.raises(KinematicsError, match="not 3 finite"):
        forward(strokes)
