"""The real mini-Delta gripper over a serial port.

Unlike the original host code, this driver waits for the firmware's ``~``
acknowledgement (with a timeout) instead of sleeping a fixed time, waits for
the board's reset after opening the port, and turns every failure into a
:class:`GripperError` whose message says what happened on which port.

An ack carries no command id, so it is matched to its move by order: after a
move timed out, its ack is still owed. Before the next move the driver takes
that late ack if it came, or waits for it until ``ack_timeout_s`` after the
timeout (twice the timeout after the move was sent); only then is the next
move sent, so a late ack within that window never confirms a later move. If
none came, the command was lost (the firmware ignores a frame it cannot
decode) or the board is stuck: it is reset (DTR) before the next move. A
board still moving past that window that the reset does not reboot could
still answer late, which is why ``ack_timeout_s`` (3 s) is well above the
longest move (< 2 s).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import serial

from .protocol import AckParser, encode_command

BAUDRATE = 57600


class GripperError(RuntimeError):
    """The gripper did not do what it was told; the message says why and where."""


class GripperTimeout(GripperError):
    """No acknowledgement came within the timeout."""


class GripperGone(GripperError):
    """The serial port failed or vanished (unplugged, board lost power)."""


class DeltaSerial:
    """The gripper's firmware over a serial port (a device path, a pty or ``loop://``).

    Parameters
    ----------
    port : str
        Anything ``serial.serial_for_url`` opens.
    baudrate : int
        57600 for the original firmware.
    ack_timeout_s : float
        How long a move may take before the gripper counts as not answering.
    reset_wait_s : float
        Opening the port toggles DTR, which resets the Arduino; commands sent
        before it booted are lost, so :meth:`connect` waits this long.
    expect_ack : bool
        Wait for the firmware's ``~``. A firmware built without it (one public
        version has the ack commented out) needs ``False``: each move then
        waits ``no_ack_wait_s`` blindly, as the original host code did.
    no_ack_wait_s : float
        That blind wait.
    serial_factory : callable
        Opens the port (``serial.serial_for_url`` by default); for tests.

    Attributes
    ----------
    garbage_bytes : int
        Bytes received that were not an acknowledgement (boot noise, a
        confused board, text trailing an ack line); counted, never fatal on
        their own.
    acks : int
        Acknowledged moves.
    late_acks : int
        Acks that came after their move had timed out (consumed, never
        taken for the next move's).
    resyncs : int
        Board resets because a timed-out move's ack never came.
    stray_acks : int
        Ack lines that came when no move was waiting for one (ignored).
    """

    def __init__(self, port: str, baudrate: int = BAUDRATE, ack_timeout_s: float = 3.0,
                 reset_wait_s: float = 2.0, expect_ack: bool = True, no_ack_wait_s: float = 1.0,
                 serial_factory: Callable[..., serial.SerialBase] = serial.serial_for_url) -> None:
        self.port = port
        self.baudrate = baudrate
        self.ack_timeout_s = ack_timeout_s
        self.reset_wait_s = reset_wait_s
        self.expect_ack = expect_ack
        self.no_ack_wait_s = no_ack_wait_s
        self._factory = serial_factory
        self._ser: serial.SerialBase | None = None
        self._replies = AckParser()
        self._owed_until: float | None = None   # a timed-out move's ack may come until then
        self.acks = 0
        self.late_acks = 0
        self.resyncs = 0
        self.stray_acks = 0

    @property
    def garbage_bytes(self) -> int:
        return self._replies.garbage_bytes

    @property
    def description(self) -> str:
        return f"mini-Delta on {self.port} @ {self.baudrate}"

    @property
    def is_connected(self) -> bool:
        return self._ser is not None and self._ser.is_open

    def connect(self) -> None:
        """Open the port, reset the board and wait until it is ready."""
        self.disconnect()
        try:
            ser = self._factory(self.port, baudrate=self.baudrate, timeout=0.05, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise GripperGone(f"cannot open the gripper's port {self.port}: {exc}") from exc
        self._ser = ser
        self._reset_board()

    def _reset_board(self) -> None:
        ser = self._ser
        try:
            # A DTR low->high edge resets the Arduino (opening the port already
            # did on most hosts; doing it here makes it certain).
            ser.dtr = False
            time.sleep(0.01)
            ser.dtr = True
        except (serial.SerialException, OSError, ValueError, AttributeError):
            pass  # ptys and loop:// have no modem lines
        time.sleep(self.reset_wait_s)
        self._discard_input()
        self._owed_until = None   # a reset board owes nothing

    def disconnect(self) -> None:
        """Close the port (idempotent)."""
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass

    def _read_waiting(self) -> bytes:
        try:
            return self._ser.read(max(1, self._ser.in_waiting))
        except (serial.SerialException, OSError) as exc:
            self._lost(exc)

    def _discard_input(self) -> None:
        """Drop what is waiting (boot noise, a stray ack); it counts as garbage."""
        try:
            n = self._ser.in_waiting
            data = self._ser.read(n) if n else b""
        except (serial.SerialException, OSError) as exc:
            self._lost(exc)
        self.stray_acks += self._replies.feed(data)   # an ack nobody was owed: noise
        self._replies.reset()           # the next byte starts a line

    def _lost(self, exc: BaseException) -> None:
        port = self.port
        self.disconnect()
        raise GripperGone(f"the gripper's port {port} failed: {exc}") from exc

    def send_strokes(self, strokes: Sequence[float], pinch: bool | None = None) -> None:
        """Move the six actuators to ``strokes`` (m) and wait for the firmware's ``~``.

        ``pinch`` is what the move means (close/open); the real gripper needs
        no such hint, the simulated one tells the world.

        Raises
        ------
        DeltaProtocolError
            A stroke that is NaN or infinite (nothing is sent).
        GripperTimeout
            No ``~`` within ``ack_timeout_s`` (includes what was received instead).
        GripperGone
            The port failed; the driver is disconnected.
        """
        if not self.is_connected:
            raise GripperGone(f"the gripper on {self.port} is not connected")
        payload = encode_command(strokes)   # refuses NaN / inf before anything is sent
        if self._owed_until is not None:
            self._settle_owed_ack()
        # Noise, or a stray ack nobody was owed, must not confirm this move.
        self._discard_input()
        try:
            self._ser.write(payload)
            self._ser.flush()
        except serial.SerialTimeoutException as exc:
            raise GripperTimeout(f"writing to the gripper on {self.port} timed out: {exc}") from exc
        except (serial.SerialException, OSError) as exc:
            self._lost(exc)
        if not self.expect_ack:
            time.sleep(self.no_ack_wait_s)
            return
        if self._wait_for_ack(time.monotonic() + self.ack_timeout_s):
            self.acks += 1
            return
        self._owed_until = time.monotonic() + self.ack_timeout_s
        self._replies.reset()            # a half line at the timeout is garbage too
        got = bytes(self._replies.recent_garbage)
        detail = (f"; received other bytes instead: {got!r}"
                  if got else "; nothing received (no power, wrong port, or the board reset)")
        raise GripperTimeout(
            f"no '~' acknowledgement from the gripper on {self.port} "
            f"within {self.ack_timeout_s:g} s{detail}")

    def _settle_owed_ack(self) -> None:
        """Consume the late ack of the move that timed out, or reset the board if it never comes."""
        if self._wait_for_ack(self._owed_until):
            self.late_acks += 1
            self._owed_until = None
            return
        # The board may still be busy with that move (its loop has no timeout)
        # or never took it: a reset ends both, and nothing is owed after it.
        self.resyncs += 1
        self._reset_board()

    def _wait_for_ack(self, deadline: float) -> bool:
        """Read answers until an ack line or ``deadline``; other lines are garbage.

        What is already waiting is always read, even past the deadline: a late
        ack that came while nobody was asking still settles its move.
        """
        self._replies.clear_recent()
        while True:
            if self._replies.feed(self._read_waiting()):
                return True
            if time.monotonic() >= deadline:
                return False
