"""A simulated ReSkin board with the real sensor's character.

The constants below were measured once from the real recordings in
``shared/data/reskin_indentation_real.npz`` (not shipped; the product never
reads it) with::

    d = np.load("reskin_indentation_real.npz")
    rest = (d["port"] == board) & (d["contact"] == 0)
    d["reskin"][rest].astype(float).mean(0).round(1)      # -> REST_FRAMES[board]

Noise (std while holding still, 3.2 uT X/Y, 4.7 uT Z), quantization (0.2 uT
X/Y, 0.3227 uT Z) and the temperature range (19-25 deg C) are those of the
same file (see ``shared/data/README.md``).  Temperatures come out in steps of
1/45.2 deg C, as in the file (``T * 45.2`` is an integer there).

Drift: baselines wander by tens of uT over minutes, temperatures by about a
degree; both are Ornstein-Uhlenbeck processes sampled on a 30 s grid and
interpolated linearly, so a reading depends only on the seed and its index,
never on how the caller chunks its reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..daemon import RealClock
from .framing import N_VALUES, _B_COLS, _T_COLS, encode_ascii, encode_binary

__all__ = ["SimulatedSkin", "SkinBatch", "REST_FRAMES", "RATE_HZ"]

#: mean rest frame per board (1-3), binary order T0, Bx0, By0, Bz0, ..., Bz4
REST_FRAMES = {
    1: [21.4, -540.2, 926.1, 31.2, 23.6, -439.3, 2735.5, -336.0, 24.2, 1323.6,
        -1245.7, 426.4, 23.3, 792.5, -55.2, -105.9, 22.8, 2569.5, -776.0, -244.6],
    2: [21.3, 499.5, 1491.0, -192.8, 24.1, 1010.2, 3304.1, 1058.2, 23.4, 1214.4,
        -2740.1, 732.4, 21.2, 291.5, 513.4, 115.6, 24.0, 804.4, -1708.8, -126.8],
    3: [23.1, -141.1, -347.0, -71.1, 20.8, -19.8, 1594.6, -174.3, 21.4, -221.6,
        -2188.8, 146.7, 22.5, 2084.1, -464.2, 187.9, 22.1, 2149.7, -206.9, 4.9],
}
RATE_HZ = 400.0
NOISE_XY_UT, NOISE_Z_UT = 3.2, 4.7
QUANT_XY_UT, QUANT_Z_UT = 0.2, 0.3227
RANGE_XY_UT, RANGE_Z_UT = 6500.0, 10500.0
TEMP_LSB_C = 1.0 / 45.2
NOISE_T_C = 0.09
TEMP_RANGE_C = (19.0, 25.0)
DRIFT_B_UT, DRIFT_B_TAU_S = 20.0, 300.0  # OU std and time constant
DRIFT_T_C, DRIFT_T_TAU_S = 0.8, 900.0
# knots 30 s apart, linearly interpolated: smooth ramps (~1 uT per 10 s),
# so over a 1 s grasp the drift is far below the 3-5 uT noise
DRIFT_STEP_S = 30.0

# per B column: is it a Z axis (every third B channel)
_IS_Z = np.array([(c % 4) == 3 for c in _B_COLS])


@dataclass
class SkinBatch:
    """Readings produced by one ``read``: (n, 20) float32 and their sim times (n,)."""

    readings: np.ndarray
    t: np.ndarray

    def __len__(self) -> int:
        return len(self.readings)


class _OrnsteinUhlenbeck:
    """A vector OU process on a fixed time grid, extended lazily, interpolated."""

    def __init__(self, rng: np.random.Generator, dim: int, std: float, tau: float, step: float):
        self._rng, self._std, self._step = rng, std, step
        self._a = float(np.exp(-step / tau))
        self._knots = [rng.normal(0.0, std, dim)]
        self._base = 0  # grid index of self._knots[0]

    def at(self, t: np.ndarray) -> np.ndarray:
        """Values at times ``t`` >= 0 (s since start), shape (len(t), dim).

        Times must not go back before the previous call's earliest time
        (knots before it are forgotten, so a long run stays small).
        """
        u = np.asarray(t, dtype=np.float64) / self._step
        j = np.floor(u).astype(np.int64)
        need = int(j.max()) + 2
        scale = self._std * np.sqrt(1.0 - self._a**2)
        while self._base + len(self._knots) < need:
            prev = self._knots[-1]
            self._knots.append(self._a * prev + self._rng.normal(0.0, scale, prev.shape))
        forget = int(j.min()) - self._base
        if forget > 0:
            del self._knots[:forget]
            self._base += forget
        k = np.asarray(self._knots)
        w = (u - j)[:, None]
        j = j - self._base
        return k[j] * (1.0 - w) + k[j + 1] * w


class SimulatedSkin:
    """A ReSkin board producing readings at 400 Hz of its clock's time.

    Parameters
    ----------
    seed : int
        Seeds noise and drift; the same seed gives the same readings.
    board : {1, 2, 3}
        Which real board's rest baselines to use.
    contact : callable, optional
        ``contact() -> (15,)`` uT to add to Bx, By, Bz of chips 0-4 (the
        simulated world's ``tactile_delta``).  Called once per ``read`` and
        applied to that read's readings.  Default: no contact.
    clock : object with ``now()``, optional
        Whose seconds the 400 Hz run on (default: real monotonic time).
    rate_hz : float
        Frame rate.
    """

    def __init__(self, seed: int = 0, board: int = 1, contact: Callable[[], np.ndarray] | None = None,
                 clock=None, rate_hz: float = RATE_HZ):
        if board not in REST_FRAMES:
            raise ValueError(f"SimulatedSkin board must be one of {sorted(REST_FRAMES)}, got {board!r}")
        if not rate_hz > 0:
            raise ValueError(f"SimulatedSkin rate_hz must be > 0, got {rate_hz!r}")
        self.seed, self.board, self.rate_hz = seed, board, float(rate_hz)
        self.contact = contact
        self.clock = clock or RealClock()
        self._rest = np.asarray(REST_FRAMES[board], dtype=np.float64)
        # one generator per quantity, so chunked reads draw the same numbers
        self._noise_b_rng = np.random.default_rng([seed, board, 1])
        self._noise_t_rng = np.random.default_rng([seed, board, 3])
        self._drift_b = _OrnsteinUhlenbeck(np.random.default_rng([seed, board, 2]), len(_B_COLS),
                                           DRIFT_B_UT, DRIFT_B_TAU_S, DRIFT_STEP_S)
        self._drift_t = _OrnsteinUhlenbeck(np.random.default_rng([seed, board, 4]), len(_T_COLS),
                                           DRIFT_T_C, DRIFT_T_TAU_S, DRIFT_STEP_S)
        self._noise_std = np.where(_IS_Z, NOISE_Z_UT, NOISE_XY_UT)
        self._quant = np.where(_IS_Z, QUANT_Z_UT, QUANT_XY_UT)
        self._range = np.where(_IS_Z, RANGE_Z_UT, RANGE_XY_UT)
        self.t0 = self.clock.now()
        self.index = 0  # index of the next reading since start

    def skip_to_now(self) -> None:
        """Forget the backlog: the next reading is due at the clock's now.

        For a daemon started a while after the skin was made, so its first
        poll doesn't emit a burst of readings from the past.
        """
        self.t0 = self.clock.now() - self.index / self.rate_hz

    def due(self, until_t: float | None = None) -> int:
        """How many readings are due up to ``until_t`` (default: the clock's now)."""
        until_t = self.clock.now() if until_t is None else until_t
        last = int(np.floor((until_t - self.t0) * self.rate_hz + 1e-9))
        return max(0, last + 1 - self.index)

    def read(self, n: int | None = None, until_t: float | None = None) -> SkinBatch:
        """The next readings: ``n`` of them, or all due up to ``until_t`` / now.

        Returns a :class:`SkinBatch` of (n, 20) float32 readings in the
        firmware's binary order and their sim timestamps.
        """
        if n is None:
            n = self.due(until_t)
        if n < 0:
            raise ValueError(f"SimulatedSkin.read: n must be >= 0, got {n}")
        k = self.index + np.arange(n)
        t_rel = k / self.rate_hz
        self.index += n
        out = np.empty((n, N_VALUES), dtype=np.float64)
        if n == 0:
            return SkinBatch(out.astype(np.float32), t_rel + self.t0)
        delta = np.zeros(len(_B_COLS))
        if self.contact is not None:
            delta = np.asarray(self.contact(), dtype=np.float64).reshape(len(_B_COLS))
        b = (self._rest[_B_COLS] + self._drift_b.at(t_rel) + delta
             + self._noise_b_rng.normal(0.0, 1.0, (n, len(_B_COLS))) * self._noise_std)
        b = np.clip(np.round(b / self._quant) * self._quant, -self._range, self._range)
        temp = (self._rest[_T_COLS] + self._drift_t.at(t_rel)
                + self._noise_t_rng.normal(0.0, NOISE_T_C, (n, len(_T_COLS))))
        temp = np.clip(temp, *TEMP_RANGE_C)
        out[:, _B_COLS] = b
        out[:, _T_COLS] = np.round(temp / TEMP_LSB_C) * TEMP_LSB_C
        return SkinBatch(out.astype(np.float32), t_rel + self.t0)

    def read_bytes(self, n: int | None = None, until_t: float | None = None,
                   fmt: str = "binary") -> tuple[bytes, SkinBatch]:
        """Like :meth:`read`, also encoded as the firmware would send it.

        Returns ``(data, batch)``; ``fmt`` is ``"binary"`` (82-byte frames)
        or ``"ascii"`` (2-decimal lines, so values round-trip only to 0.01).
        """
        batch = self.read(n, until_t)
        if fmt == "binary":
            return encode_binary(batch.readings), batch
        if fmt == "ascii":
            return encode_ascii(batch.readings), batch
        raise ValueError(f"reskin format must be 'binary' or 'ascii', got {fmt!r}")


def serve_pty(skin: SimulatedSkin, fmt: str = "binary", seconds: float | None = None,
              on_ready: Callable[[str], None] | None = None) -> int:
    """Stream a simulated board into a pseudo-terminal, as the firmware would.

    Lets the serial backend and any serial tool (including the public
    ``reskin-sensor`` driver) run without hardware: point them at the path
    passed to ``on_ready`` (printed by ``.venv/bin/python -m hw_daemons.reskin.sim``).
    Writes what is due every 2.5 ms of real time until ``seconds`` pass
    (forever if None).  Returns the number of readings written (a write the
    full pty buffer refuses, with no reader, is dropped and not counted).
    """
    import os
    import time
    import tty

    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    path = os.ttyname(slave)
    # nobody reading must not stall the board: when the pty's buffer is
    # full the rest of a write is lost, as on a host that doesn't read
    os.set_blocking(master, False)
    if on_ready is not None:
        on_ready(path)
    skin.skip_to_now()
    written, t_end = 0, None if seconds is None else time.monotonic() + seconds
    try:
        while t_end is None or time.monotonic() < t_end:
            data, batch = skin.read_bytes(fmt=fmt)
            if data:
                try:
                    n = os.write(master, data)
                    written += n * len(batch) // len(data)  # readings fully written
                except BlockingIOError:
                    pass
            time.sleep(1.0 / skin.rate_hz)
    except KeyboardInterrupt:
        pass
    finally:
        os.close(master)
        os.close(slave)
    return written


def main(argv=None) -> int:
    """``.venv/bin/python -m hw_daemons.reskin.sim``: a simulated board on a pty."""
    import argparse

    ap = argparse.ArgumentParser(description="Stream a simulated ReSkin board into a pty (Ctrl-C stops).")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--board", type=int, default=1, choices=sorted(REST_FRAMES))
    ap.add_argument("--format", default="binary", choices=["binary", "ascii"])
    ap.add_argument("--seconds", type=float, default=None, help="stop after this long (default: never)")
    args = ap.parse_args(argv)
    n = serve_pty(SimulatedSkin(seed=args.seed, board=args.board), fmt=args.format, seconds=args.seconds,
                  on_ready=lambda p: print(f"simulated ReSkin on {p} ({args.format}); Ctrl-C stops", flush=True))
    print(f"wrote {n} readings")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
