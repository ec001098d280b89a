"""A fake mini-Delta firmware on a pty, for tests (never imported by the product).

The fake owns the master side of a pseudo-terminal; the driver opens the
slave path (``fake.port``) as if it were ``/dev/ttyACM0``. It parses the
firmware's frames, decodes the ``lin_actuator`` messages into ``commands`` and
answers according to ``mode``:

- ``"ok"``: ``~\\r\\n`` after ``move_time_s`` (like the firmware once its PI loops converge);
- ``"late_once"``: the next command is answered only after ``late_ack_s`` (a
  finger that was slow to converge), later ones as ``"ok"``; the board stays
  deaf meanwhile, as the firmware's blocking move loop does;
- ``"fake_ack"``: debug text with lines that merely start with ``~``, never an ack;
- ``"silent"``: never answers (no power, wrong board);
- ``"garbage"``: answers with noise that holds no acknowledgement;
- ``"noisy_ok"``: noise first, then a proper ``~`` line;
- ``"reset"``: the next command resets the board: it is lost, the board is
  deaf for ``reset_time_s``, prints boot noise, then behaves as ``"ok"``.

``unplug()`` closes the master side, as a yanked USB cable would.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty

from hw_daemons.delta.protocol import DeltaProtocolError, FrameParser, decode_lin_actuator

NOISE = b"\x00\xffMC init \x13\x37garbage\x01\x02"


class FakeDeltaFirmware:
    def __init__(self, mode: str = "ok", move_time_s: float = 0.01, reset_time_s: float = 0.2,
                 late_ack_s: float = 0.6) -> None:
        self.mode = mode
        self.move_time_s = move_time_s
        self.reset_time_s = reset_time_s
        self.late_ack_s = late_ack_s
        self.commands: list[list[float]] = []
        self.received_at: list[float] = []   # monotonic time each command was read
        self.acked_at: list[float] = []      # ... and its ack written
        self.ids: list[int] = []
        self.bad_payloads = 0
        self.parser = FrameParser()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="fake-delta", daemon=True)
        self._thread.start()

    # -- the firmware's loop -------------------------------------------------
    def _run(self) -> None:
        deaf_until = 0.0
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.02)
            except (OSError, ValueError):
                return
            if not ready:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:
                return
            if time.monotonic() < deaf_until:
                continue
            for payload in self.parser.feed(data):
                try:
                    msg = decode_lin_actuator(payload)
                except DeltaProtocolError:
                    self.bad_payloads += 1
                    continue
                if self.mode != "reset":     # a reset loses the command
                    with self._lock:
                        self.commands.append(msg.joint_pos)
                        self.ids.append(msg.id)
                        self.received_at.append(time.monotonic())
                deaf_until = self._answer()

    def _answer(self) -> float:
        mode = self.mode
        if mode == "ok":
            time.sleep(self.move_time_s)
            self._ack()
        elif mode == "late_once":
            self.mode = "ok"
            time.sleep(self.late_ack_s)
            self._ack()
        elif mode == "noisy_ok":
            self._write(NOISE + b"\r\n")
            time.sleep(self.move_time_s)
            self._ack()
        elif mode == "fake_ack":
            self._write(b"MC dbg\r\n~oops\r\n~ \r\nx~\r\n~~\r\n")
        elif mode == "garbage":
            self._write(NOISE * 3)
        elif mode == "reset":
            self.mode = "ok"
            # The boot noise comes after the board's reboot, in the background.
            threading.Timer(self.reset_time_s, self._write, args=(NOISE + b"\r\n",)).start()
            return time.monotonic() + self.reset_time_s
        return 0.0

    def _ack(self) -> None:
        self.acked_at.append(time.monotonic())
        self._write(b"~\r\n")

    def _write(self, data: bytes) -> None:
        try:
            os.write(self._master, data)
        except OSError:
            pass

    # -- test controls -------------------------------------------------------
    def unplug(self) -> None:
        """Close the master side: the driver's next read or write fails."""
        self._stop.set()
        self._thread.join(timeout=1)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def close(self) -> None:
        self.unplug()

    def __enter__(self) -> "FakeDeltaFirmware":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
