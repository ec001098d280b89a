"""A fake ReSkin board on a pty, and byte streams built from real recordings.

Tests only; never imported by the product.  The board is the master side of
a pseudo-terminal in raw mode; the driver opens ``board.port``, a symlink in
a temporary folder standing in for ``/dev/serial/by-id/...``, so that
``unplug()`` (close the master and remove the link, as a yanked USB cable
does) and ``replug()`` (a new pty behind the same link) look to the driver
like the real thing.
"""

from __future__ import annotations

import os
import struct
import tty
from pathlib import Path

import numpy as np

from hw_daemons.reskin.framing import FRAME_BYTES, encode_binary

REPO = Path(__file__).resolve().parents[2]
REAL_DATA = REPO.parent / "shared" / "data" / "reskin_indentation_real.npz"


def real_frames(n: int | None = None, start: int = 0) -> np.ndarray:
    """(n, 20) float32 frames of the real recordings, binary order."""
    r = np.load(REAL_DATA)["reskin"]
    return r[start:] if n is None else r[start : start + n]


def float_with_crlf(near: float, at: int = 0) -> np.float32:
    """A float32 near ``near`` whose little-endian bytes hold ``0d 0a`` at byte ``at`` (0-2).

    ``at=0`` changes only the low mantissa bytes, so the value stays close
    to ``near``: a perfectly plausible reading that fakes a line ending.
    """
    raw = bytearray(struct.pack("<f", near))
    raw[at : at + 2] = b"\r\n"
    return np.frombuffer(bytes(raw), dtype="<f4")[0]


def shock_frames(n: int, seed: int = 0) -> np.ndarray:
    """Frames a static-shocked board streams: zeros, NaNs, absurd temperatures."""
    rng = np.random.default_rng(seed)
    out = np.zeros((n, 20), np.float32)
    kind = rng.integers(0, 3, n)
    out[kind == 1] = np.nan
    out[kind == 2, 0::4] = -273.0
    out[kind == 2, 1::4] = 1.0
    return out


class FakeReskinBoard:
    """The board side of a pty; write frames with :meth:`send`.

    Parameters
    ----------
    folder : path
        Where the by-id style symlink ``board.port`` lives.
    """

    def __init__(self, folder):
        self.port = str(Path(folder) / "usb-fake-ReSkin-if00")
        self.master: int | None = None
        self.replug()

    def replug(self) -> None:
        """Plug in: a fresh pty pair behind ``port``."""
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        self.master, self._slave = master, slave
        if os.path.lexists(self.port):
            os.unlink(self.port)
        os.symlink(os.ttyname(slave), self.port)

    def unplug(self) -> None:
        """Yank the cable: the link vanishes and reads on the open port fail."""
        if os.path.lexists(self.port):
            os.unlink(self.port)
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self.master = None

    def send(self, data: bytes | np.ndarray) -> None:
        """Write bytes (or (n, 20) frames, encoded as binary frames) to the host."""
        if isinstance(data, np.ndarray):
            data = encode_binary(data)
        view = memoryview(data)
        while len(view):
            n = os.write(self.master, view[:4096])
            view = view[n:]

    def close(self) -> None:
        if self.master is not None:
            self.unplug()


__all__ = ["FRAME_BYTES", "FakeReskinBoard", "float_with_crlf", "real_frames", "shock_frames"]
