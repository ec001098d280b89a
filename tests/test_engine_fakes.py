"""A tiny deterministic rig and classifier for engine tests (and a test of the fake itself).

FakeRig: a stack whose layer gaps sit at fixed heights; the layers pinched at
close follow from the height of the slide. Its readings carry the pinched
count in column 0, and FakeModel predicts that column, so a test can steer
the classifier's decisions (``wrong`` maps true -> predicted).
"""

from __future__ import annotations

import time

import numpy as np

from station.rig import NotSimulated, Readings, Rig, RigInterrupted

START = (0.45, 0.0, 0.26)
# fingertip z during the slide -> layers pinched: above 0.240 none; 0.2365-0.240: 1; ...
GAPS = ((0.2400, 0), (0.2365, 1), (0.2335, 2), (0.2300, 3))


def layers_at(z: float) -> int:
    for top, layers in GAPS:
        if z >= top:
            return layers
    return 3


class FakeRig(Rig):
    def __init__(self, simulated=True, step_delay=0.0, slip=False, rate=400.0):
        self.simulated = simulated
        self.step_delay = step_delay
        self.slip = slip
        self.rate = rate
        self.pos = list(START)
        self.closed = False
        self.pinched = 0
        self.slide_z = None
        self.t = 0.0
        self.calls: list[str] = []
        self.stops = 0
        self.resets = 0
        self.fail_next: Exception | None = None
        self.lifted = False

    def _act(self, name, cancel=None):
        """One motion: ``step_delay`` real seconds, cut short (not done) when ``cancel`` is set."""
        self.calls.append(name)
        if self.fail_next is not None:
            exc, self.fail_next = self.fail_next, None
            raise exc
        _wait(self.step_delay, cancel, name)
        self.t += 0.5

    def start_pose(self, cancel=None):
        self._act("start_pose", cancel)
        self.pos = list(START)
        self.lifted = False

    def move(self, dx, dy, dz, cancel=None):
        self._act(f"move({dx:+.3f},{dy:+.3f},{dz:+.3f})", cancel)
        if dx > 0:
            self.slide_z = self.pos[2]
        if self.closed and dz > 0.03:
            self.lifted = True
        self.pos = [self.pos[0] + dx, self.pos[1] + dy, self.pos[2] + dz]

    def close_gripper(self, cancel=None):
        self._act("close", cancel)
        self.closed = True
        self.pinched = layers_at(self.slide_z) if self.slide_z is not None else 0

    def open_gripper(self, cancel=None):
        self._act("open", cancel)
        self.closed = False
        self.pinched = 0

    def start_z(self):
        return START[2]

    def record(self, duration_s, cancel=None):
        self.calls.append(f"record({duration_s})")
        _wait(self.step_delay * 4, cancel, "recording")
        n = int(duration_s * self.rate)
        t = self.t + np.arange(n) / self.rate
        self.t += duration_s
        b = np.zeros((n, 15), np.float32)
        b[:, 0] = self.pinched if self.closed else -1
        return Readings(b, np.full((n, 5), 21.0, np.float32), t, t + 1.7e9,
                        t_start=float(t[0]) if n else self.t, t_end=self.t)

    def stop(self):
        self.stops += 1
        self.calls.append("stop")
        self.closed = False

    def recover(self, cancel=None):
        if cancel is not None and cancel.is_set():
            raise RigInterrupted("recover cut short")  # as DaemonRig's commands are
        self.calls.append("recover")

    def set_cloth(self, cloth=None, cancel=None):
        if not self.simulated:
            raise NotSimulated("no")
        self.resets += 1

    def ground_truth(self, cancel=None):
        if not self.simulated:
            raise NotSimulated("no")
        held = self.pinched if self.lifted else 0
        if self.lifted and self.slip:
            held = max(0, held - 1)
        return {"layers_pinched": self.pinched, "layers_held": held,
                "slipped": bool(self.slip and self.lifted), "cloth": "gray_towel"}


def _wait(seconds, cancel, what):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if cancel is not None and cancel.is_set():
            raise RigInterrupted(f"{what} cut short")
        time.sleep(0.005)


class FakeModel:
    """Predicts column 0 of each reading (the fake's pinched count), optionally remapped."""

    def __init__(self, wrong: dict | None = None):
        self.wrong = wrong or {}

    def predict(self, b, baseline=None):
        true = np.clip(np.round(np.asarray(b)[:, 0]), 0, 3).astype(int)
        return np.array([self.wrong.get(int(x), int(x)) for x in true])

    def decide(self, b, baseline=None):
        from analysis.classifier import Decision

        pred = self.predict(b)
        counts = np.bincount(pred, minlength=4)
        return Decision(int(np.argmax(counts)), tuple(int(c) for c in counts), pred)


def test_fake_rig_pinches_by_height():
    rig = FakeRig()
    rig.start_pose()
    rig.move(0, 0, 0.237 - 0.26)
    rig.move(0.04, 0, 0)
    rig.move(0, 0, 0.02)
    rig.close_gripper()
    assert rig.pinched == 1
    r = rig.record(0.45)
    assert len(r) == 180 and set(FakeModel().predict(r.b)) == {1}
