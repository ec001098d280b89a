"""The emergency stop over the wire opens the gripper even while a close is still running."""

from hw_daemons.commands import CommandFailed
from hw_daemons.protocol import BUSY
from station.rig_daemons import DaemonRig


class FakeClient:
    def __init__(self, busy_times=0):
        self.busy_times, self.calls = busy_times, []

    def call(self, cmd, **args):
        self.calls.append(cmd)
        if self.busy_times:
            self.busy_times -= 1
            raise CommandFailed(BUSY, "delta is busy with another command", "delta")
        return {}


def test_stop_keeps_asking_the_busy_gripper_to_open():
    rig = DaemonRig.__new__(DaemonRig)   # no daemons needed: only the stop path
    rig._stop_clients = {"franka": FakeClient(), "delta": FakeClient(busy_times=3)}
    rig.stop()
    assert rig._stop_clients["franka"].calls == ["stop"]
    assert rig._stop_clients["delta"].calls == ["open"] * 4
