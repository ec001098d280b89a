"""A batch of readings as the ``reskin`` stream carries it, and the same bytes straight from a few frames.

The stream's arrays (docs/architecture.md, "The ReSkin reading"): ``b`` (n, 15)
float32, ``temp`` (n, 5) float32, ``t_mono`` / ``t_wall`` (n,) float64.

At 400 Hz a read holds one frame (a few when the daemon was kept waiting), and
the binary decoder has already checked that frame's 20 values as Python floats
(``Decoded.values``). One ``struct`` call packs them, with the times, into the
message's data frame; making four numpy arrays and encoding them generically
cost more than the rest of the reading (issue 9: the daemon's CPU at 400 Hz).
The bytes are the arrays' own, bit for bit (float32 -> float -> float32 is
exact): ``tests/test_fuzz_devices.py`` checks it.
"""

from __future__ import annotations

import struct
from operator import itemgetter

import msgpack
import numpy as np

from ..protocol import Layout, Packed, layout
from .framing import N_VALUES, b_channels, temperatures

__all__ = ["batch_arrays", "packed_batch", "packed_one", "one_reading_fields", "FEW"]

#: batches of up to this many frames are packed from their values
FEW = 8

_B_COLS = tuple(c for c in range(N_VALUES) if c % 4 != 0)   # Bx, By, Bz of chips 0-4
_T_COLS = tuple(range(0, N_VALUES, 4))                      # T of chips 0-4
_B_OF, _T_OF, _WIRE_ORDER = itemgetter(*_B_COLS), itemgetter(*_T_COLS), itemgetter(*_B_COLS, *_T_COLS)


def batch_arrays(readings: np.ndarray, t_mono: np.ndarray, t_wall: np.ndarray) -> dict[str, np.ndarray]:
    """The stream's arrays of (n, 20) readings in binary order and their times."""
    return {"b": b_channels(readings), "temp": temperatures(readings), "t_mono": t_mono, "t_wall": t_wall}


def _shape(n: int) -> tuple[struct.Struct, Layout]:
    kept = layout((("b", "<f4", (n, 15)), ("temp", "<f4", (n, 5)), ("t_mono", "<f8", (n,)), ("t_wall", "<f8", (n,))))
    b_pad, t_pad = (len(p) for p in kept.pads[:2]) if kept.pads else (0, 0)
    return struct.Struct(f"<{15 * n}f{b_pad}x{5 * n}f{t_pad}x{2 * n}d"), kept


_SHAPES = [_shape(n) for n in range(FEW + 1)]
_ONE, _ONE_LAYOUT = _SHAPES[1]


def packed_batch(values: list[tuple], t_mono: list[float], t_wall: list[float]) -> Packed:
    """The stream's arrays of at most ``FEW`` frames' values (20 floats each, binary order), packed."""
    if len(values) == 1:
        return packed_one(values[0], t_mono[0], t_wall[0])
    fmt, kept = _SHAPES[len(values)]
    b = [x for v in values for x in _B_OF(v)]
    temp = [x for v in values for x in _T_OF(v)]
    return Packed(kept, fmt.pack(*b, *temp, *t_mono, *t_wall))


def packed_one(values: tuple, t_mono: float, t_wall: float) -> Packed:
    """:func:`packed_batch` of one frame (the usual read at 400 Hz)."""
    # tuple.__new__: Packed's own (a NamedTuple's) is a Python function, a third of this one's cost
    return _new_tuple(Packed, (_ONE_LAYOUT, _ONE.pack(*_WIRE_ORDER(values), t_mono, t_wall)))


_new_tuple = tuple.__new__


def _one_fields_start(stuck: bool) -> bytes:
    health = {"stuck": stuck, "locked": True, "invalid_frames": 0, "dropped_bytes": 0}
    return (b"\x83" + msgpack.packb("n") + msgpack.packb(1) + msgpack.packb("health") + msgpack.packb(health)
            + msgpack.packb("first_index") + b"\xcf")   # then first_index as a uint64


_ONE_FIELDS = {False: _one_fields_start(False), True: _one_fields_start(True)}
_U64 = struct.Struct(">Q")


def one_reading_fields(first_index: int, stuck: bool) -> bytes:
    """The fields of a batch of one clean frame, as msgpack (``protocol.encode_stream`` takes
    them so): ``{"n": 1, "health": {"stuck": stuck, "locked": True, "invalid_frames": 0,
    "dropped_bytes": 0}, "first_index": first_index}``. Packing that map at every reading cost
    more than the frame's own work."""
    return _ONE_FIELDS[stuck] + _U64.pack(first_index)
