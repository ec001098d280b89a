"""The serial driver against a fake firmware on a pty: acks, timeouts, noise, resets, unplugs."""

import time

import numpy as np
import pytest

from hw_daemons.delta.driver import DeltaSerial, GripperGone, GripperTimeout
from hw_daemons.delta.kinematics import close_fingertips, inverse
from tests.mocks.fake_delta import FakeDeltaFirmware

STROKES = inverse(close_fingertips())


@pytest.fixture
def fake():
    f = FakeDeltaFirmware()
    yield f
    f.close()


def _driver(fake, timeout=0.3):
    d = DeltaSerial(fake.port, ack_timeout_s=timeout, reset_wait_s=0.01)
    d.connect()
    return d


def test_move_waits_for_ack_and_sends_the_strokes(fake):
    fake.move_time_s = 0.1
    d = _driver(fake, timeout=2.0)
    t0 = time.monotonic()
    d.send_strokes(STROKES)
    assert time.monotonic() - t0 >= 0.1          # it waited for the firmware, not a fixed sleep
    assert d.acks == 1
    assert fake.ids == [1]
    assert np.allclose(fake.commands[0][:6], STROKES, atol=1e-7)
    assert np.allclose(fake.commands[0][6:], 0.03)
    d.disconnect()


def test_silent_gripper_times_out_with_a_clear_error(fake):
    fake.mode = "silent"
    d = _driver(fake)
    with pytest.raises(GripperTimeout, match=rf"no '~' acknowledgement.*{fake.port}.*0.3 s.*nothing received"):
        d.send_strokes(STROKES)
    assert d.is_connected                        # a silent board is not an unplugged one
    fake.mode = "ok"
    d.ack_timeout_s = 5.0                         # generous: the machine may be busy
    d.send_strokes(STROKES)                       # and it recovers on the next command
    assert d.acks == 1


def test_garbage_is_reported_and_counted_not_taken_for_an_ack(fake):
    fake.mode = "garbage"
    d = _driver(fake, timeout=1.0)
    with pytest.raises(GripperTimeout, match="other bytes instead"):
        d.send_strokes(STROKES)
    assert d.garbage_bytes > 0
    fake.mode = "ok"
    d.ack_timeout_s = 5.0
    d.send_strokes(STROKES)
    assert d.acks == 1


def test_noise_before_a_proper_ack_line_is_tolerated(fake):
    fake.mode = "noisy_ok"
    d = _driver(fake, timeout=5.0)
    d.send_strokes(STROKES)
    assert d.acks == 1 and d.garbage_bytes > 0


def test_reset_mid_command_times_out_then_next_command_works(fake):
    fake.mode = "reset"
    fake.reset_time_s = 0.2
    d = _driver(fake, timeout=0.3)
    with pytest.raises(GripperTimeout):
        d.send_strokes(STROKES)
    time.sleep(0.05)                             # the board's boot noise arrives
    d.ack_timeout_s = 5.0
    d.send_strokes(STROKES)                       # stale noise is discarded, not an ack
    assert d.acks == 1
    assert len(fake.commands) == 1                # the first command was lost in the reset


def test_unplugged_port_raises_gone_and_disconnects(fake):
    d = _driver(fake)
    fake.unplug()
    with pytest.raises(GripperGone, match=fake.port):
        d.send_strokes(STROKES)
    assert not d.is_connected
    with pytest.raises(GripperGone, match="not connected"):
        d.send_strokes(STROKES)


def test_missing_port_names_it():
    d = DeltaSerial("/dev/does-not-exist-delta", reset_wait_s=0)
    with pytest.raises(GripperGone, match="does-not-exist-delta"):
        d.connect()


def test_loop_url_works_with_serial_for_url():
    # loop:// echoes our own frame back: no line starts with '~', so it times out cleanly.
    d = DeltaSerial("loop://", ack_timeout_s=0.1, reset_wait_s=0)
    d.connect()
    with pytest.raises(GripperTimeout, match="other bytes"):
        d.send_strokes(STROKES)
    d.disconnect()


def test_firmware_without_ack_gets_a_blind_wait_not_an_error(fake):
    fake.mode = "silent"
    d = DeltaSerial(fake.port, reset_wait_s=0.01, expect_ack=False, no_ack_wait_s=0.05)
    d.connect()
    d.send_strokes(STROKES)
    deadline = time.monotonic() + 5
    while not fake.commands and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(fake.commands) == 1 and d.acks == 0


# -- acks matched to their move (issue 9, item 5) ----------------------------


def test_a_late_ack_never_confirms_the_next_move(fake):
    # ack_timeout 0.4 s, a firmware that answers after 0.6 s: move 1 times out;
    # its late ack used to confirm move 2 after 0.2 s, long before move 2's own.
    fake.mode, fake.late_ack_s = "late_once", 0.75
    d = _driver(fake, timeout=0.5)
    with pytest.raises(GripperTimeout):
        d.send_strokes(STROKES)
    d.ack_timeout_s = 5.0                       # move 2's own ack: generous, the machine may be busy
    d.send_strokes(STROKES)
    done = time.monotonic()
    assert len(fake.acked_at) == 2
    assert done >= fake.acked_at[1]             # confirmed by its own ack
    assert fake.received_at[1] >= fake.acked_at[0]   # sent once the late ack was in
    assert d.acks == 1 and d.late_acks == 1


def test_a_gripper_that_is_always_late_never_confirms_a_move(fake):
    # each ack comes 0.6 s after its move, inside the window a late ack is waited for
    # (another ack_timeout_s after the timeout): each is consumed before the next move
    fake.mode, fake.move_time_s = "ok", 0.6
    d = _driver(fake, timeout=0.3)
    for _ in range(3):
        with pytest.raises(GripperTimeout):
            d.send_strokes(STROKES)
    assert d.acks == 0


def test_only_the_exact_ack_line_counts(fake):
    fake.mode = "fake_ack"           # "MC dbg\r\n~oops\r\n~ \r\nx~\r\n~~\r\n"
    d = _driver(fake, timeout=0.5)
    with pytest.raises(GripperTimeout, match="other bytes instead"):
        d.send_strokes(STROKES)
    assert d.acks == 0 and d.garbage_bytes > 0


def test_no_answer_at_all_resets_the_board_before_the_next_move(fake):
    fake.mode = "silent"
    d = _driver(fake, timeout=0.2)
    with pytest.raises(GripperTimeout):
        d.send_strokes(STROKES)
    fake.mode = "ok"
    d.ack_timeout_s = 5.0
    d.send_strokes(STROKES)          # no late ack came: resynchronised by a reset, then sent
    assert d.acks == 1 and d.resyncs == 1


def test_a_late_ack_that_came_while_nobody_asked_still_settles_its_move(fake):
    fake.mode, fake.late_ack_s = "late_once", 0.4
    d = _driver(fake, timeout=0.2)
    with pytest.raises(GripperTimeout):
        d.send_strokes(STROKES)
    deadline = time.monotonic() + 5
    while len(fake.acked_at) < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.3)                  # the ack waits in the port; the window for it has passed
    d.ack_timeout_s = 5.0
    d.send_strokes(STROKES)
    assert d.late_acks == 1 and d.resyncs == 0 and d.acks == 1


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_strokes_never_reach_the_wire(fake, bad):
    d = _driver(fake)
    strokes = list(STROKES)
    strokes[2] = bad
    with pytest.raises(ValueError, match="not finite"):
        d.send_strokes(strokes)
    time.sleep(0.05)
    assert fake.commands == [] and fake.parser.skipped_bytes == 0
