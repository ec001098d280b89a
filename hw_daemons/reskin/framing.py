"""Bulk decoders for the ReSkin firmware's serial frames.

Two firmware variants exist (see ``shared/reference/hardware.md``):

* **binary burst** (the default): per frame 5 chips x ``{f32 T, Bx, By, Bz}``
  little-endian (80 bytes) followed by ``\\r\\n`` -- 82 bytes, no header,
  counter or checksum;
* **ASCII**: per chip ``x<TAB>y<TAB>z<TAB>t<TAB>`` with 2 decimals, then
  ``\\r\\n``.  Temperature is *last* per chip here, *first* in binary.

Both decoders take whatever bytes are waiting (``feed(data)``), decode every
complete frame in one go with numpy and keep a partial frame for the next
feed.  Readings always come out in the binary order ``T0, Bx0, By0, Bz0, ...,
T4, Bx4, By4, Bz4`` as (n, 20) float32.

Why structure and not just ``\\r\\n``: a float's four bytes can contain
``0d 0a``, so a single line-ending check can lock onto the wrong offset (the
public driver does exactly that).  The binary decoder locks only where
``\\r\\n`` recurs at the same offset mod 82 for ``LOCK_FRAMES`` consecutive
frames whose values are finite with plausible temperatures.
"""

from __future__ import annotations

import bisect
import math
import struct
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "FRAME_BYTES",
    "N_CHIPS",
    "N_VALUES",
    "Decoded",
    "FrameDecoder",
    "AsciiFrameDecoder",
    "make_decoder",
    "encode_binary",
    "encode_ascii",
    "frame_health",
    "b_channels",
    "temperatures",
]

N_CHIPS = 5
N_VALUES = 4 * N_CHIPS  # T, Bx, By, Bz per chip
PAYLOAD_BYTES = 4 * N_VALUES  # 80
FRAME_BYTES = PAYLOAD_BYTES + 2  # 82 with the trailing \r\n

#: consecutive well-formed, plausible frames needed to lock onto a boundary
LOCK_FRAMES = 3
#: consecutive frames with \r\n at one (unique) offset that lock even when the
#: values are invalid (a static-shocked board still frames correctly); long
#: enough that float bytes can't fake it by chance
STRUCT_LOCK_FRAMES = 8

#: bytes judged at once when looking for a lock: several 4 KiB reads (one
#: window per feed), but not a whole large buffer when the lock comes early
LOCK_WINDOW_BYTES = 16384

#: a locked run is followed frame by frame up to this long, then decoded in bulk
SHORT_RUN_FRAMES = 8

#: the original lab's "broken frame" rules
MAX_EXACT_ZEROS = 5
TEMP_MIN_C = 10.0
TEMP_MAX_C = 40.0
#: |B| above this is not a magnetometer reading (range is +-6.5 / +-10.5 mT);
#: used only to judge a lock candidate, not to reject frames
PLAUSIBLE_B_UT = 20000.0
#: a chip's temperature can't move more than this between two frames 2.5 ms
#: apart (real recordings: at most 0.64 deg C).  Used to accept a lock: bytes
#: inserted inside a frame leave a well-framed tail whose head (T0 first) is
#: garbage; this catches it.
TEMP_STEP_MAX_C = 1.5
#: problem descriptions kept per feed
MAX_PROBLEMS = 5
#: identical readings for this many consecutive frames = stuck stream
STUCK_FRAMES = 50

_T_COLS = np.arange(0, N_VALUES, 4)
_FRAME_VALUES = struct.Struct(f"<{N_VALUES}f")
_B_COLS = np.array([c for c in range(N_VALUES) if c % 4 != 0])


def b_channels(readings: np.ndarray) -> np.ndarray:
    """The 15 magnetic channels (Bx, By, Bz of chips 0-4) of (n, 20) readings (a new C-order array)."""
    return readings.take(_B_COLS, axis=1)   # take: a third of fancy indexing's cost, same array


def temperatures(readings: np.ndarray) -> np.ndarray:
    """The 5 chip temperatures (deg C) of (n, 20) readings (a new C-order array)."""
    return readings[:, 0::4].copy()   # _T_COLS, by a slice: cheaper than fancy indexing


# What both decoders count since they were made (the daemon's heartbeat counters come from these).
TOTAL_COUNTS = ("frames", "invalid_frames", "dropped_runs", "dropped_bytes", "parse_errors")


@dataclass
class Decoded:
    """What one ``feed`` produced.

    Attributes
    ----------
    readings : (n, 20) float32
        Valid frames in binary order (T0, Bx0, By0, Bz0, ..., Bz4).
    frames : int
        Number of valid frames returned (``len(readings)``).
    invalid_frames : int
        Properly framed frames dropped for their values (see ``health``).
    dropped_runs : int
        Runs of bytes that belonged to no frame (garbage, truncated frames)
        that *started* in this feed.
    dropped_bytes : int
        Bytes discarded in this feed.
    parse_errors : int
        Framing breaks (binary: an expected ``\\r\\n`` missing) or malformed
        lines (ASCII).
    health : dict
        Counts per reason for invalid frames (``zeros``, ``nonfinite``,
        ``temp_range``) in this feed, plus the decoder's current state:
        ``stuck`` (bool), ``locked`` (bool).
    problems : list of str
        What went wrong and where (stream byte offsets since the decoder
        was made), at most ``MAX_PROBLEMS`` per feed, for logs and heartbeats.
    values : list of tuple, or None
        The readings' 20 values each as Python floats, when the binary
        decoder's few-frame path read them so (the daemon packs them straight
        into the stream's bytes, ``reskin.wire``); else None.
    """

    readings: np.ndarray
    frames: int = 0
    invalid_frames: int = 0
    dropped_runs: int = 0
    dropped_bytes: int = 0
    parse_errors: int = 0
    health: dict = field(default_factory=dict)
    problems: list = field(default_factory=list)
    values: list | None = None

    def note(self, problem: str) -> None:
        if len(self.problems) < MAX_PROBLEMS:
            self.problems.append(problem)


def frame_health(values: np.ndarray) -> dict[str, np.ndarray]:
    """Per-frame validity checks on (n, 20) float32 frames in binary order.

    Returns boolean (n,) masks ``zeros`` (more than 5 values exactly 0),
    ``nonfinite`` (any NaN/inf), ``temp_range`` (a temperature outside
    10-40 deg C) and ``bad`` (any of them).
    """
    zeros = np.count_nonzero(values == 0.0, axis=1) > MAX_EXACT_ZEROS
    nonfinite = ~np.isfinite(values).all(axis=1)
    t = values[:, _T_COLS]
    with np.errstate(invalid="ignore"):
        temp_range = ~((t >= TEMP_MIN_C) & (t <= TEMP_MAX_C)).all(axis=1)
    return {
        "zeros": zeros,
        "nonfinite": nonfinite,
        "temp_range": temp_range,
        "bad": zeros | nonfinite | temp_range,
    }


def _plausible(values: np.ndarray) -> bool:
    """Whether (k, 20) consecutive frames look like real readings (to accept a lock)."""
    return bool(_plausible_runs(values[None])[0])


def _plausible_runs(values: np.ndarray) -> np.ndarray:
    """:func:`_plausible` for many candidates at once: (n, k, 20) -> (n,) bool.

    One vectorized pass, so a stream with a lock candidate at every offset
    (``\\r\\n`` only, say) costs the same per byte as any other.
    """
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(values).all(axis=(1, 2))
        ok &= (np.count_nonzero(values == 0.0, axis=2) <= MAX_EXACT_ZEROS).all(axis=1)
        t = values[:, :, _T_COLS]
        ok &= ((t >= TEMP_MIN_C) & (t <= TEMP_MAX_C)).all(axis=(1, 2))
        if values.shape[1] > 1:
            ok &= (np.abs(np.diff(t, axis=1)) <= TEMP_STEP_MAX_C).all(axis=(1, 2))
        ok &= (np.abs(values[:, :, _B_COLS]) <= PLAUSIBLE_B_UT).all(axis=(1, 2))
    return ok


def _floats_at_every_offset(a: np.ndarray) -> np.ndarray:
    """f[i] = the little-endian float32 in bytes a[i:i+4], for every i (len(a) - 3 of them)."""
    if len(a) < 4:
        return np.empty(0, np.float32)
    u = a[:-3].astype(np.uint32)
    u |= a[1:-2].astype(np.uint32) << 8
    u |= a[2:-1].astype(np.uint32) << 16
    u |= a[3:].astype(np.uint32) << 24
    return u.view(np.float32)


#: where the values of ``k`` consecutive frames starting at offset 0 lie, as byte
#: offsets of their floats: (k, 20), for gathering from _floats_at_every_offset
def _value_offsets(k: int) -> np.ndarray:
    return np.arange(k)[:, None] * FRAME_BYTES + 4 * np.arange(N_VALUES)[None, :]


_LOCK_OFFSETS = _value_offsets(LOCK_FRAMES)
_LOCK_T_OFFSETS = _LOCK_OFFSETS[:, _T_COLS].ravel()


class _HealthTracker:
    """Checks decoded frames, drops invalid ones, tracks the stuck-stream state."""

    def __init__(self):
        self.reset()

    def reset(self):
        self._last: tuple | None = None   # the last good frame's 20 values (floats)
        self._same_run = 0

    @property
    def stuck(self) -> bool:
        return self._same_run >= STUCK_FRAMES - 1

    def check(self, values: np.ndarray, out: Decoded) -> np.ndarray:
        """Return the valid rows of ``values``; count the rest into ``out``."""
        good = values
        # the batch-wide test is cheap and stricter (zeros spread over frames
        # count together), so the per-frame one runs only when it fails
        if len(values) and not _all_good(values):
            h = frame_health(values)
            bad = h["bad"]
            n_bad = int(bad.sum())
            if n_bad:
                counts = {key: int(h[key].sum()) for key in ("zeros", "nonfinite", "temp_range")}
                for key, n in counts.items():
                    out.health[key] = out.health.get(key, 0) + n
                out.invalid_frames += n_bad
                out.note(f"{n_bad} invalid frames dropped: more than {MAX_EXACT_ZEROS} zeros "
                         f"{counts['zeros']}, NaN/inf {counts['nonfinite']}, temperature outside "
                         f"{TEMP_MIN_C:g}-{TEMP_MAX_C:g} C {counts['temp_range']}")
                good = values[~bad]
        if len(good):
            self.track_stuck(good, tuple(good[-1].tolist()),
                             tuple(good[-2].tolist()) if len(good) >= 2 else self._last)
        return good

    def follow(self, values: tuple) -> None:
        """:meth:`track_stuck` for one good frame's 20 values."""
        self._same_run = self._same_run + 1 if values == self._last else 0
        self._last = values

    def track_stuck(self, good: np.ndarray, last: tuple, prev: tuple | None):
        """Follow the run of identical consecutive readings across feeds.

        ``last`` / ``prev``: the values of ``good``'s last frame and of the frame
        before it (``good[-2]``, or the previous feed's last: ``self._last``).
        """
        self_last, self._last = self._last, last
        if prev is None or last != prev:  # floats: -0.0 == 0.0, NaN != NaN, as numpy compares
            self._same_run = 0  # the trailing run is broken: cheap exit
            return
        seq = good if self_last is None else np.concatenate([np.array([self_last], np.float32), good])
        same = (seq[1:] == seq[:-1]).all(axis=1)
        breaks = np.flatnonzero(~same)
        if len(breaks) == 0:
            self._same_run += len(same)
        else:
            self._same_run = len(same) - 1 - int(breaks[-1])


def _clean_frame(buf: bytes, at: int) -> tuple | None:
    """The 20 values of the frame at byte ``at`` of ``buf`` (floats), or None if it lacks its
    ``\\r\\n`` or breaks a health rule (:func:`frame_health`'s, in plain Python)."""
    if not buf.startswith(b"\r\n", at + PAYLOAD_BYTES):
        return None
    v = _FRAME_VALUES.unpack_from(buf, at)
    t = v[0::4]
    if min(t) < TEMP_MIN_C or max(t) > TEMP_MAX_C:
        return None
    # a product neither 0 nor inf/NaN: no value is 0, inf or NaN (the usual frame, one call);
    # else the exact rules (sum: NaN or inf if any value is; 20 float32 can't overflow a double)
    p = math.prod(v)
    if not (p and math.isfinite(p)) and (v.count(0.0) > MAX_EXACT_ZEROS or not math.isfinite(sum(v))):
        return None
    return v


def _all_good(values: np.ndarray) -> bool:
    """Whether no frame of (n, 20) values breaks a health rule (batch-wide test)."""
    if not np.isfinite(values).all():
        return False
    if np.count_nonzero(values == 0.0) > MAX_EXACT_ZEROS:  # maybe spread over frames
        return False
    t = values[:, _T_COLS]
    return bool(t.min() >= TEMP_MIN_C and t.max() <= TEMP_MAX_C)


class FrameDecoder:
    """Stateful bulk decoder for the binary burst frames (82 bytes each).

    ``feed(data)`` accepts any chunk of the byte stream and returns a
    :class:`Decoded` with every complete valid frame; a trailing partial
    frame is kept for the next call.  Running totals are in ``totals``.

    Frames with invalid values (more than 5 exact zeros, NaN/inf, a
    temperature outside 10-40 deg C) are properly framed, so they are not
    dropped bytes: they are counted in ``invalid_frames`` and per reason in
    ``health`` and left out of ``readings``.
    """

    format = "binary"

    def __init__(self):
        self.totals = dict.fromkeys(TOTAL_COUNTS, 0)
        self._health = _HealthTracker()
        self._pending = b""
        self._offset = 0  # stream byte offset of self._pending[0]
        self._locked = False
        self._in_drop_run = False

    @property
    def locked(self) -> bool:
        """Whether the decoder currently knows where frames start."""
        return self._locked

    @property
    def pending_bytes(self) -> int:
        """Bytes held back for the next feed (a partial frame or lock search)."""
        return len(self._pending)

    def reset(self) -> int:
        """Forget the stream position (e.g. after a reconnect).

        Held-back bytes are counted as dropped.  Returns their number.
        """
        n = len(self._pending)
        if n:
            self.totals["dropped_bytes"] += n
            if not self._in_drop_run:
                self.totals["dropped_runs"] += 1
        self._offset += n
        self._pending = b""
        self._locked = False
        self._in_drop_run = False
        self._health.reset()
        return n

    def feed(self, data: bytes) -> Decoded:
        """Decode every complete frame in the held-back bytes plus ``data``."""
        buf = self._pending + bytes(data) if self._pending else bytes(data)
        if self._locked and len(buf) <= SHORT_RUN_FRAMES * FRAME_BYTES:
            out = self._feed_few(buf)
            if out is not None:
                return out
        a = np.frombuffer(buf, dtype=np.uint8)
        out = Decoded(readings=np.empty((0, N_VALUES), np.float32))
        chunks: list[np.ndarray] = []
        pos = 0
        if self._locked:
            # the common case: one vectorized pass over aligned frames
            values, n_ok, broke = self._decode_aligned(a, pos)
            if n_ok:
                chunks.append(values)
                pos += n_ok * FRAME_BYTES
            if broke:
                self._lose_boundary(out, pos)
        if not self._locked:
            pos = self._relock(buf, a, pos, out, chunks)
        self._pending = buf[pos:]
        self._offset += pos
        if chunks:
            values = chunks[0] if len(chunks) == 1 else np.concatenate(chunks)
            out.readings = self._health.check(values, out)
        out.frames = len(out.readings)
        out.health["stuck"] = bool(self._health.stuck)
        out.health["locked"] = self._locked
        for key in self.totals:
            self.totals[key] += getattr(out, key)
        return out

    def feed_frame(self, data: bytes) -> tuple | None:
        """:meth:`feed` for the usual read at 400 Hz, with nothing made but the values.

        When the decoder is locked, holds nothing back and ``data`` is exactly one
        frame passing every rule, returns its 20 values (floats, binary order)
        with the decoder's state and totals advanced as :meth:`feed` would.
        Otherwise returns None having changed nothing: then :meth:`feed` decodes
        ``data`` and counts what is wrong.  (``Decoded`` and the readings array
        cost more than the frame's checks: issue 9, the daemon's CPU at 400 Hz.)
        """
        if self._pending or not self._locked or len(data) != FRAME_BYTES:
            return None
        v = _clean_frame(data, 0)
        if v is None:
            return None
        self._health.follow(v)
        self._offset += FRAME_BYTES
        self.totals["frames"] += 1
        return v

    @property
    def stuck(self) -> bool:
        """Whether the last ``STUCK_FRAMES`` good readings were all the same."""
        return self._health._same_run >= STUCK_FRAMES - 1   # (_HealthTracker.stuck, one call fewer)

    # -- internals ---------------------------------------------------------

    def _feed_few(self, buf: bytes) -> Decoded | None:
        """The locked steady state at 400 Hz, a frame or a few per read, without numpy's passes.

        The general path's dozen numpy calls cost more than such a frame; here
        each frame is checked in plain Python by the same rules.  Returns None,
        having changed nothing, as soon as a frame lacks its ``\\r\\n`` or breaks a
        health rule: the general path then decodes ``buf`` and counts what is wrong.
        """
        n = len(buf) // FRAME_BYTES
        frames = []
        for at in range(0, n * FRAME_BYTES, FRAME_BYTES):
            v = _clean_frame(buf, at)
            if v is None:
                return None
            frames.append(v)
        health = self._health
        if n:
            readings = np.ndarray((n, N_VALUES), "<f4", buf, 0, (FRAME_BYTES, 4)).copy()
            health.track_stuck(readings, frames[-1], frames[-2] if n >= 2 else health._last)
        else:
            readings = np.empty((0, N_VALUES), np.float32)
        end = n * FRAME_BYTES
        self._pending = buf[end:]
        self._offset += end
        self.totals["frames"] += n
        return Decoded(readings, frames=n, health={"stuck": health.stuck, "locked": True}, values=frames)

    def _lose_boundary(self, out: Decoded, pos: int) -> None:
        # an expected \r\n is missing: lost the boundary
        self._locked = False
        out.parse_errors += 1
        if len(out.problems) < MAX_PROBLEMS:
            out.note(f"frame boundary lost at stream byte {self._offset + pos}: "
                     f"no \\r\\n at the end of the 82-byte frame starting there")

    def _relock(self, buf: bytes, a: np.ndarray, pos: int, out: Decoded, chunks: list) -> int:
        """Find frames from ``pos`` on, however often the boundary is lost and found again.

        Appends the good frames' values to ``chunks``; returns where the
        held-back bytes begin.  The lock candidates are judged once per window
        of ``LOCK_WINDOW_BYTES`` (:class:`_LockSearch`), and a short locked run is
        followed by comparing two bytes per frame, so relocking every few
        frames costs little; a long run is decoded in one numpy pass.
        """
        search = None
        starts: list[int] = []      # good frames of short runs, gathered at the end
        n = len(buf)
        while True:
            if search is None or not search.judges(pos):
                search = _LockSearch(a, pos)
            start, keep_from = search.first_lock(pos)
            if start is None:
                # nothing to lock onto: drop what can no longer start a lock,
                # keep the rest for the next window or for when more bytes arrive
                self._drop(out, pos, keep_from - pos)
                pos = keep_from
                if search.complete:
                    break
                continue
            start = self._extend_back(a, pos, start)
            self._drop(out, pos, start - pos)
            self._in_drop_run = False
            pos = start
            self._locked = True
            for _ in range(SHORT_RUN_FRAMES):
                if pos + FRAME_BYTES > n or buf[pos + PAYLOAD_BYTES : pos + FRAME_BYTES] != b"\r\n":
                    break
                starts.append(pos)
                pos += FRAME_BYTES
            else:
                if starts:
                    chunks.append(_gather(a, starts))
                    starts = []
                values, k, _ = self._decode_aligned(a, pos)
                if k:
                    chunks.append(values)
                    pos += k * FRAME_BYTES
            if pos + FRAME_BYTES > n:
                break                   # locked; the rest of this frame comes with the next feed
            self._lose_boundary(out, pos)
        if starts:
            chunks.append(_gather(a, starts))
        return pos

    def _drop(self, out: Decoded, pos: int, n: int):
        if n <= 0:
            return
        if len(out.problems) < MAX_PROBLEMS:
            a = self._offset + pos
            out.note(f"dropped {n} bytes at stream bytes {a}-{a + n - 1}: no frame boundary there")
        out.dropped_bytes += n
        if not self._in_drop_run:
            out.dropped_runs += 1
            self._in_drop_run = True

    @staticmethod
    def _decode_aligned(a: np.ndarray, pos: int):
        """Decode frames from ``pos`` (a frame boundary) until one lacks its \\r\\n.

        Returns (values (k, 20) float32, k, broke) where ``broke`` says a
        complete frame without its \\r\\n was met after the k good ones.
        """
        n = (len(a) - pos) // FRAME_BYTES
        if n == 0:
            return None, 0, False
        fr = a[pos : pos + n * FRAME_BYTES].reshape(n, FRAME_BYTES)
        ok = (fr[:, PAYLOAD_BYTES] == 13) & (fr[:, PAYLOAD_BYTES + 1] == 10)
        if ok.all():
            k, broke = n, False
        else:
            k, broke = int(np.argmin(ok)), True
        if k == 0:
            return None, 0, broke
        values = np.ascontiguousarray(fr[:k, :PAYLOAD_BYTES]).view("<f4")
        return values.astype(np.float32, copy=False), k, broke

    def _extend_back(self, a: np.ndarray, pos: int, start: int) -> int:
        """Step back over valid frames just before a lock found after garbage.

        A good frame ending exactly where the locked frame starts (its \\r\\n
        right before ``start``) and continuing it is part of the same run; keep it.
        """
        while start - FRAME_BYTES >= pos:
            s = start - FRAME_BYTES
            if not (a[start - 2] == 13 and a[start - 1] == 10):
                break
            if not _plausible(_frames_at(a, s, 2)):
                break
            start = s
        return start


def _gather(a: np.ndarray, starts: list[int]) -> np.ndarray:
    """The (len(starts), 20) values of the frames starting at those bytes of ``a``."""
    idx = np.asarray(starts)[:, None] + np.arange(PAYLOAD_BYTES)[None, :]
    return a[idx].view("<f4")


def _frames_at(a: np.ndarray, s: int, k: int) -> np.ndarray:
    """The (k, 20) values of ``k`` frames starting at byte ``s`` of ``a``."""
    raw = a[s : s + k * FRAME_BYTES].reshape(k, FRAME_BYTES)[:, :PAYLOAD_BYTES]
    return np.ascontiguousarray(raw).view("<f4")


class _LockSearch:
    """Where frames may start in a window of one feed's bytes, worked out for the window at once.

    Two ways to lock at byte ``s``:

    * ``LOCK_FRAMES`` frames from ``s`` end in ``\\r\\n`` and their values are
      plausible (:func:`_plausible`);
    * ``STRUCT_LOCK_FRAMES`` frames from ``s`` end in ``\\r\\n``, no other
      offset within a frame has such a run (a stuck stream with ``0d 0a``
      inside its floats has several), and a first frame that would pass as a
      reading passes the lock test itself (it may be the intact tail of a
      frame with garbage inserted in its head).  A board streaming invalid
      values still frames correctly; this finds it.

    Every candidate offset is judged in a few numpy passes over the window, so the
    cost per byte does not depend on how many candidates a stream has (a
    ``\\r\\n``-only stream has one at every other byte) nor on how often the
    lock is lost and found again within a feed.
    """

    def __init__(self, a: np.ndarray, lo: int = 0):
        w = a[lo : lo + LOCK_WINDOW_BYTES]
        self.lo, self.end = lo, lo + len(w)
        self.complete = self.end == len(a)   # the window reaches the end of the bytes held
        crlf = np.zeros(len(w), dtype=bool)
        if len(w) >= 2:
            crlf[:-1] = (w[:-1] == 13) & (w[1:] == 10)
        f = _floats_at_every_offset(w)
        # sorted lists of offsets in a (bisect on a list is cheaper than numpy here)
        self.plausible = (self._plausible_starts(self._runs(crlf, LOCK_FRAMES), f) + lo).tolist()
        self._f, self._ok8 = f, self._runs(crlf, STRUCT_LOCK_FRAMES)
        self.runs8 = (np.flatnonzero(self._ok8) + lo).tolist()
        self._structural: tuple[list, list] | None = None   # judged when first needed

    def structural(self) -> tuple[list[int], list[int]]:
        """(offsets passing the structural lock, candidates that need more bytes to be judged)."""
        if self._structural is None:
            ok, undecided = self._structural_starts(self._ok8, self._f)
            self._structural = (ok + self.lo).tolist(), (undecided + self.lo).tolist()
        return self._structural

    def judges(self, pos: int) -> bool:
        """Whether every lock that could start at ``pos`` can be judged in this window."""
        return self.lo <= pos and (self.complete or pos + (STRUCT_LOCK_FRAMES + 1) * FRAME_BYTES <= self.end)

    @staticmethod
    def _runs(crlf: np.ndarray, k: int) -> np.ndarray:
        """ok[s]: the k frames starting at s all end in \\r\\n (for every s they fit)."""
        m = len(crlf) - k * FRAME_BYTES + 1
        if m <= 0:
            return np.zeros(0, dtype=bool)
        ok = crlf[PAYLOAD_BYTES : PAYLOAD_BYTES + m].copy()
        for j in range(1, k):
            off = PAYLOAD_BYTES + j * FRAME_BYTES
            ok &= crlf[off : off + m]
        return ok

    @staticmethod
    def _plausible_starts(ok3: np.ndarray, f: np.ndarray) -> np.ndarray:
        cands = np.flatnonzero(ok3)
        if not len(cands):
            return cands
        # Cheap first: the 15 temperatures must be in range, each test only on
        # the survivors of the last; then every rule at once.
        t_ok = (f >= TEMP_MIN_C) & (f <= TEMP_MAX_C)
        for off in _LOCK_T_OFFSETS:
            cands = cands[t_ok[cands + off]]
            if not len(cands):
                return cands
        return cands[_plausible_runs(f[cands[:, None, None] + _LOCK_OFFSETS[None]])]

    @staticmethod
    def _structural_starts(ok8: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(offsets passing the structural lock, candidates that need more bytes to be judged)."""
        cands = np.flatnonzero(ok8)
        # unique: no other run within the next frame's length; judged only
        # where all of those offsets could already hold a run
        decided = cands + FRAME_BYTES <= len(ok8)
        undecided = cands[~decided]
        cands = cands[decided]
        counts = np.concatenate([[0], np.cumsum(ok8)])
        cands = cands[counts[cands + FRAME_BYTES] - counts[cands + 1] == 0]
        if not len(cands):
            return cands, undecided
        first = f[cands[:, None, None] + _value_offsets(2)[None]]          # (n, 2, 20)
        bad = frame_health(first.reshape(-1, N_VALUES))["bad"].reshape(-1, 2)
        head_ok = bad[:, 0] | (_plausible_runs(first[:, :1]) & (bad[:, 1] | _plausible_runs(first)))
        return cands[head_ok], undecided

    def first_lock(self, pos: int) -> tuple[int | None, int]:
        """(the earliest lock at or after ``pos`` or None, where to keep bytes from if None)."""
        i = bisect.bisect_left(self.plausible, pos)
        best = self.plausible[i] if i < len(self.plausible) else None
        i = bisect.bisect_left(self.runs8, pos)
        if i < len(self.runs8) and (best is None or self.runs8[i] < best):
            # a long \r\n run starts before the first plausible lock: judge it
            structural, undecided = self.structural()
            i = bisect.bisect_left(structural, pos)
            if i < len(structural) and (best is None or structural[i] < best):
                best = structural[i]
            i = bisect.bisect_left(undecided, pos)
            if i < len(undecided) and (best is None or undecided[i] < best):
                return None, undecided[i]    # an earlier structural lock may be there: wait for more bytes
        if best is not None:
            return best, best
        # a lock needs STRUCT_LOCK_FRAMES frames at most: bytes before that tail can't start one
        return None, max(pos, self.end - STRUCT_LOCK_FRAMES * FRAME_BYTES)


# -- ASCII ------------------------------------------------------------------

# bytes that may appear inside an ASCII line: digits . - + e E (and the
# letters of nan/inf, which then fail the health check rather than parsing)
_ASCII_OK = np.zeros(256, dtype=bool)
for _c in b"0123456789.-+eEnaifNAIF\t":
    _ASCII_OK[_c] = True


class AsciiFrameDecoder:
    """Stateful bulk decoder for the ASCII firmware (one line per frame).

    Same interface as :class:`FrameDecoder`.  A line is well formed when it
    has 20 tab-terminated numbers and ends in ``\\r\\n``; anything else is a
    parse error and its bytes are dropped.  A line longer than
    ``MAX_LINE_BYTES`` without a newline is dropped as garbage.

    Parameters
    ----------
    skip_first_line : bool
        Drop the first line after construction or :meth:`reset`.  A port
        opened mid-stream starts mid-line, and a cut line such as
        ``1.20\\t917.20\\t...`` still looks well formed, so it cannot be
        told apart by its shape.  Its bytes count as dropped, not as a parse
        error.  Pass False when the bytes are known to start at a line.
    """

    format = "ascii"
    MAX_LINE_BYTES = 4096

    def __init__(self, skip_first_line: bool = True):
        self.totals = dict.fromkeys(TOTAL_COUNTS, 0)
        self.skip_first_line = skip_first_line
        self._health = _HealthTracker()
        self._pending = b""
        self._offset = 0  # stream byte offset of self._pending[0]
        self._at_start = skip_first_line

    locked = property(lambda self: True)
    stuck = property(lambda self: self._health.stuck)

    def feed_frame(self, data: bytes) -> None:
        """No shortcut for ASCII lines: always None, so :meth:`feed` decodes ``data``
        (the same interface as :meth:`FrameDecoder.feed_frame`)."""
        return None

    @property
    def pending_bytes(self) -> int:
        return len(self._pending)

    def reset(self) -> int:
        """Forget the partial line (after a reconnect); counts it as dropped."""
        n = len(self._pending)
        if n:
            self.totals["dropped_bytes"] += n
            self.totals["dropped_runs"] += 1
        self._offset += n
        self._pending = b""
        self._health.reset()
        self._at_start = self.skip_first_line
        return n

    def feed(self, data: bytes) -> Decoded:
        """Decode every complete line in the held-back bytes plus ``data``."""
        buf = self._pending + bytes(data) if self._pending else bytes(data)
        out = Decoded(readings=np.empty((0, N_VALUES), np.float32))
        if self._at_start:
            cut = buf.find(b"\n") + 1
            if cut == 0:
                self._hold(buf, out, parse_error=False)  # still no line at all
                return self._finish(out)
            out.dropped_bytes, out.dropped_runs = cut, 1
            buf = buf[cut:]
            self._offset += cut
            self._at_start = False
        end = buf.rfind(b"\n") + 1
        if end == 0:
            self._hold(buf, out)
            return self._finish(out)
        base, self._offset = self._offset, self._offset + end
        self._hold(buf[end:], out)   # after the offset moved: it is the tail's
        a = np.frombuffer(buf, dtype=np.uint8, count=end)
        nl = np.flatnonzero(a == 10)
        starts = np.concatenate([[0], nl[:-1] + 1])
        ends = nl  # index of each '\n'
        # a well-formed line: ... \t \r \n with exactly 20 tabs, only number
        # characters, and no empty field (no tab right after a tab / at start)
        bad_char = np.concatenate([[0], np.cumsum(~_ASCII_OK[a])])
        tabs = np.concatenate([[0], np.cumsum(a == 9)])
        dtab = np.zeros(len(a), dtype=bool)
        dtab[1:] = (a[1:] == 9) & (a[:-1] == 9)
        dtabs = np.concatenate([[0], np.cumsum(dtab)])
        body_end = ends - 1  # the '\r'
        has_cr = (ends - starts >= 1) & (a[np.maximum(body_end, 0)] == 13)
        n_bad = bad_char[body_end] - bad_char[starts]
        n_tabs = tabs[body_end] - tabs[starts]
        n_dtab = dtabs[body_end] - dtabs[starts]
        first_tab = a[np.minimum(starts, len(a) - 1)] == 9
        ok = has_cr & (n_bad == 0) & (n_tabs == N_VALUES) & (n_dtab == 0) & ~first_tab
        ok &= a[np.maximum(body_end - 1, 0)] == 9  # last field tab-terminated
        values, parsed_ok = self._parse(buf, starts[ok], body_end[ok])
        ok_idx = np.flatnonzero(ok)
        ok[ok_idx[~parsed_ok]] = False
        # malformed lines: count and drop (a half line right after connecting
        # is the common case)
        bad_idx = np.flatnonzero(~ok)
        if len(bad_idx):
            out.parse_errors += len(bad_idx)
            out.dropped_bytes += int((ends[bad_idx] - starts[bad_idx] + 1).sum())
            # consecutive malformed lines form one run
            out.dropped_runs += int(1 + np.count_nonzero(np.diff(bad_idx) > 1))
            for i in bad_idx[:MAX_PROBLEMS].tolist():
                line = buf[starts[i] : ends[i] + 1]
                out.note(f"malformed line at stream byte {base + int(starts[i])}: {line[:60]!r}")
        if len(values):
            # ASCII per chip is x, y, z, t; binary order is t, x, y, z
            values = values.reshape(-1, N_CHIPS, 4)[:, :, [3, 0, 1, 2]].reshape(-1, N_VALUES)
            with np.errstate(over="ignore"):    # a number past float32 becomes inf: a nonfinite frame
                values = values.astype(np.float32)
            out.readings = self._health.check(values, out)
        return self._finish(out)

    def _hold(self, tail: bytes, out: Decoded, parse_error: bool = True) -> None:
        """Keep ``tail`` (bytes after the last line end) for the next feed, unless it
        is already longer than any line: then it is garbage, dropped and counted, so
        the held bytes stay bounded whatever the stream (a line end followed by
        megabytes of digits included)."""
        if len(tail) > self.MAX_LINE_BYTES:
            out.dropped_bytes += len(tail)
            out.dropped_runs += 1
            out.parse_errors += int(parse_error)
            out.note(f"dropped {len(tail)} bytes at stream byte {self._offset}: "
                     f"no line end within {self.MAX_LINE_BYTES} bytes")
            self._offset += len(tail)
            tail = b""
        self._pending = tail

    def _finish(self, out: Decoded) -> Decoded:
        out.frames = len(out.readings)
        out.health["stuck"] = bool(self._health.stuck)
        out.health["locked"] = True
        for key in self.totals:
            self.totals[key] += getattr(out, key)
        return out

    @staticmethod
    def _parse(buf: bytes, starts: np.ndarray, stops: np.ndarray):
        """Parse well-formed lines in bulk; fall back line by line on error."""
        if len(starts) == 0:
            return np.empty((0, N_VALUES), np.float64), np.zeros(0, bool)
        lines = [buf[s:e] for s, e in zip(starts.tolist(), stops.tolist())]
        try:
            vals = np.array(b"".join(lines).split(), dtype=np.float64)
            return vals.reshape(-1, N_VALUES), np.ones(len(lines), bool)
        except ValueError:
            pass
        rows, good = [], np.zeros(len(lines), bool)
        for i, ln in enumerate(lines):
            try:
                rows.append(list(map(float, ln.split())))   # stops at the first bad number
                good[i] = True
            except ValueError:
                continue
        vals = np.array(rows).reshape(-1, N_VALUES) if rows else np.empty((0, N_VALUES))
        return vals, good


def make_decoder(fmt: str):
    """A fresh decoder for firmware format ``"binary"`` or ``"ascii"``."""
    if fmt == "binary":
        return FrameDecoder()
    if fmt == "ascii":
        return AsciiFrameDecoder()
    raise ValueError(f"reskin format must be 'binary' or 'ascii', got {fmt!r}")


# -- encoders (the firmware's side; used by the simulator and tests) ---------


def encode_binary(readings: np.ndarray) -> bytes:
    """Binary burst frames for (n, 20) readings in binary order."""
    r = np.ascontiguousarray(readings, dtype="<f4").reshape(-1, N_VALUES)
    out = np.empty((len(r), FRAME_BYTES), dtype=np.uint8)
    out[:, :PAYLOAD_BYTES] = r.view(np.uint8).reshape(len(r), PAYLOAD_BYTES)
    out[:, PAYLOAD_BYTES] = 13
    out[:, PAYLOAD_BYTES + 1] = 10
    return out.tobytes()


def encode_ascii(readings: np.ndarray) -> bytes:
    """ASCII firmware lines (x, y, z, t per chip, 2 decimals) for (n, 20) readings."""
    r = np.asarray(readings, dtype=np.float64).reshape(-1, N_CHIPS, 4)[:, :, [1, 2, 3, 0]]
    flat = r.reshape(len(r), N_VALUES)
    fmt = "%.2f\t" * N_VALUES
    return b"".join((fmt % tuple(row)).encode() + b"\r\n" for row in flat.tolist())
