"""ReSkin decoding speed: our bulk decoder vs. the public reskin-sensor 2.0.2 driver.

Run:  .venv/bin/python bench/bench_reskin_decode.py [--seconds 2] [--repeats 3] [--no-pty]

1. In memory: ``FrameDecoder.feed`` on the real recordings (64,350 frames)
   in read-sized chunks (4 KiB, as a serial read returns them) and in one
   piece; ASCII too.
2. Worst cases, in memory, 4 KiB feeds, both decoders: streams built to make
   the lock search or the line parser work hardest (``\r\n`` only, a lock lost
   every 3 frames, lines that look right but do not parse, ...).  Prints MB/s
   per CPU second (target >= 10 MB/s; the board sends 33 kB/s) and the
   slowest single feed.
3. From a pty, a writer process writing as fast as the reader takes: ``ReskinSerial.read()`` loop vs. ``reskin_sensor.ReSkinBase
   .get_sample()`` loop, same frames, same duration.  The writer blocks when
   the pty buffer is full, so the rate is the reader's.

Prints medians over the repeats and the ratio ours / public.  In-memory
figures are given per CPU second of the decoding thread (one core, whatever
else the machine runs) and per wall second; pty figures are wall time.
"""

from __future__ import annotations

import argparse
import faulthandler
import signal
import contextlib
import io
import multiprocessing
import os
import statistics
import sys
import time
import tty
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from hw_daemons.reskin.driver import ReskinSerial  # noqa: E402
from hw_daemons.reskin.framing import FRAME_BYTES, AsciiFrameDecoder, FrameDecoder, encode_ascii, encode_binary  # noqa: E402

DATA = REPO.parent / "shared" / "data" / "reskin_indentation_real.npz"


def frames() -> np.ndarray:
    return np.load(DATA)["reskin"]


def bench_memory(data: bytes, n_frames: int, chunk: int | None, repeats: int,
                 decoder=FrameDecoder) -> tuple[float, float]:
    """Median (wall, CPU) frames/s.  CPU = this thread's CPU time: the "one
    core" figure, which a shared machine's load doesn't distort."""
    walls, cpus = [], []
    chunks = [data] if chunk is None else [data[i : i + chunk] for i in range(0, len(data), chunk)]
    for _ in range(repeats):
        dec = decoder() if decoder is FrameDecoder else decoder(skip_first_line=False)
        t0, c0 = time.perf_counter(), time.thread_time()
        got = 0
        for c in chunks:
            got += dec.feed(c).frames
        wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
        assert got == n_frames, (got, n_frames)
        walls.append(n_frames / wall)
        cpus.append(n_frames / max(cpu, 1e-9))
    return statistics.median(walls), statistics.median(cpus)


class PtyWriter:
    """A separate process writing ``data`` round and round into a raw pty's master.

    A process, not a thread: the public driver busy-waits on ``in_waiting``
    holding the GIL, which would starve a writer thread.
    """

    def __init__(self, data: bytes):
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.data = data
        self.proc = multiprocessing.get_context("fork").Process(target=self._run, daemon=True)

    def _run(self):
        os.close(self.slave)
        data = memoryview(self.data)
        i, n = 0, len(data)
        while True:
            try:
                w = os.write(self.master, data[i : min(i + 4096, n)])
            except OSError:
                return
            i = (i + w) % n

    def __enter__(self):
        self.proc.start()
        return self

    def __exit__(self, *exc):
        self.proc.terminate()
        self.proc.join(timeout=2)
        for fd in (self.slave, self.master):
            with contextlib.suppress(OSError):
                os.close(fd)


def bench_ours_pty(data: bytes, seconds: float) -> tuple[float, dict]:
    with PtyWriter(data) as w:
        drv = ReskinSerial(w.path, timeout=0.01)
        drv.open()
        drv.read()  # lock on
        t0, got = time.perf_counter(), 0
        while time.perf_counter() - t0 < seconds:
            got += len(drv.read())
        dt = time.perf_counter() - t0
        totals = dict(drv.decoder.totals)
        drv.close()
    return got / dt, totals


def _interleaved(frames_data: bytes, seconds: float, make_reader) -> float:
    """Write 40 frames, let the reader take 40, repeat for ``seconds``.

    Writer in the same process, as in hardware.md.  One extra frame is
    written first and always stays waiting: the public driver spins until
    *more* than one frame's bytes wait, and resets its buffer above 4,000
    bytes, so 1 + 40 frames (3,362 bytes) is what it can take.
    """
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    path = os.ttyname(slave)
    chunk = 40 * FRAME_BYTES
    n_chunks = len(frames_data) // chunk - 1
    reader = None
    try:
        reader = make_reader(path)  # opening a port flushes its input: open first
        os.write(master, frames_data[-FRAME_BYTES:])
        t0, got, k = time.perf_counter(), 0, 0
        while time.perf_counter() - t0 < seconds:
            j = k % n_chunks
            os.write(master, frames_data[j * chunk : (j + 1) * chunk])
            got += reader(40)
            k += 1
        dt = time.perf_counter() - t0
    finally:
        if reader is not None:
            reader.close()
        os.close(master)
        os.close(slave)
    return got / dt


class _OursReader:
    def __init__(self, path):
        self.drv = ReskinSerial(path, timeout=0.01)
        self.drv.open()
        self.backlog = 0

    def __call__(self, n):
        # takes everything waiting (including the extra frame, once)
        while self.backlog < n:
            self.backlog += len(self.drv.read())
        self.backlog -= n
        return n

    def close(self):
        self.drv.close()


class _PublicReader:
    def __init__(self, path):
        from reskin_sensor import ReSkinBase

        class Quiet(ReSkinBase):
            def _initialize(self):  # skips a print and a blocking first read; parsing is unchanged
                pass

        self.sensor = Quiet(num_mags=5, port=path, baudrate=115200, burst_mode=True)

    def __call__(self, n):
        for _ in range(n):
            self.sensor.get_sample()
        return n

    def close(self):
        self.sensor.close()


def worst_case_streams(r: np.ndarray, n: int = 400_000) -> dict[str, bytes]:
    """Byte streams that are hardest for the decoders, each about ``n`` bytes."""
    def rep(b: bytes) -> bytes:
        return (b * (n // len(b) + 1))[:n]
    rng = np.random.default_rng(1)
    r = r[: n // FRAME_BYTES]
    shock = np.zeros((8, 20), np.float32)             # a static-shocked board: framed, invalid
    return {
        "\\r\\n only (a lock candidate every 2 bytes)": rep(b"\r\n"),
        "\\n only": rep(b"\n"),
        "zeros": bytes(n),
        "random bytes": rng.integers(0, 256, n, dtype=np.uint8).tobytes(),
        "real frames, a junk byte every 3 (relock churn)":
            b"".join(encode_binary(r[k : k + 3]) + b"\x00" for k in range(0, len(r), 3)),
        "real frames, every 4th without its \\r\\n":
            b"".join(encode_binary(r[k : k + 4])[:-2] + b"xx" for k in range(0, len(r), 4)),
        "invalid frames (structural lock), junk every 8": rep(encode_binary(shock) + b"\x07"),
        "ASCII: '1\\t' x 20 lines (framed, invalid values)": rep(b"1\t" * 20 + b"\r\n"),
        "ASCII: 'e\\t' x 20 lines (well formed, unparsable)": rep(b"e\t" * 20 + b"\r\n"),
    }


def bench_worst(data: bytes, decoder, repeats: int, chunk: int = 4096) -> tuple[float, float]:
    """Median MB per CPU second over the repeats, and the slowest feed (ms CPU) of all."""
    rates, worst = [], 0.0
    chunks = [data[i : i + chunk] for i in range(0, len(data), chunk)]
    for _ in range(repeats):
        dec = decoder()
        c0 = time.thread_time()
        for c in chunks:
            t = time.thread_time()
            dec.feed(c)
            worst = max(worst, time.thread_time() - t)
        rates.append(len(data) / max(time.thread_time() - c0, 1e-9) / 1e6)
    return statistics.median(rates), worst * 1e3


def main(argv=None) -> int:
    faulthandler.register(signal.SIGUSR1)  # kill -USR1 <pid> shows where it is
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="duration of each pty run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-pty", action="store_true", help="in-memory figures only")
    args = ap.parse_args(argv)

    r = frames()
    data = encode_binary(r)
    print(f"real frames: {len(r)} ({len(data) / 1e6:.1f} MB binary)")
    def show(what, rates):
        print(f"memory, {what:<46}: {rates[1]:10,.0f} frames/s CPU, {rates[0]:10,.0f} wall")

    show("binary, 4 KiB feeds", bench_memory(data, len(r), 4096, args.repeats))
    show("binary, one feed", bench_memory(data, len(r), None, args.repeats))
    rng = np.random.default_rng(0)
    dirty = b"".join(encode_binary(r[k : k + 20]) + rng.integers(0, 256, 30, dtype=np.uint8).tobytes()
                     for k in range(0, len(r), 20))
    show("binary, 30 junk bytes every 20 frames, 4 KiB", bench_memory(dirty, len(r), 4096, args.repeats))
    text = encode_ascii(r)
    show("ASCII, 4 KiB feeds", bench_memory(text, len(r), 4096, args.repeats, decoder=AsciiFrameDecoder))

    print("worst cases, 4 KiB feeds (MB per CPU second, median; slowest feed):")
    for name, stream in worst_case_streams(r).items():
        b = bench_worst(stream, FrameDecoder, args.repeats)
        a = bench_worst(stream, lambda: AsciiFrameDecoder(skip_first_line=False), args.repeats)
        print(f"  {name:<52}: binary {b[0]:6.1f} MB/s ({b[1]:4.2f} ms)   ASCII {a[0]:6.1f} MB/s ({a[1]:4.2f} ms)")
    if args.no_pty:
        return 0

    free, ours, pub = [], [], []
    for _ in range(args.repeats):
        rate, totals = bench_ours_pty(data, args.seconds)
        # opening the port flushes its input, so the first frame may be cut
        assert totals["dropped_runs"] <= 1 and totals["invalid_frames"] == 0, totals
        free.append(rate)
        ours.append(_interleaved(data, args.seconds, _OursReader))
        try:
            pub.append(_interleaved(data, args.seconds, _PublicReader))
        except ImportError:
            pass
    print(f"pty, ReskinSerial, free-running writer process: {statistics.median(free):10,.0f} frames/s "
          f"(median of {args.repeats} x {args.seconds:g} s)")
    o = statistics.median(ours)
    print(f"pty, 40-frame write/read cycles, ReskinSerial : {o:10,.0f} frames/s")
    if pub:
        p = statistics.median(pub)
        print(f"pty, 40-frame write/read cycles, reskin-sensor: {p:10,.0f} frames/s")
        print(f"ratio ours / public                           : {o / p:10.1f} x")
    else:
        print("reskin-sensor not installed: pip install reskin-sensor==2.0.2 for the comparison")
    return 0


if __name__ == "__main__":
    sys.exit(main())
