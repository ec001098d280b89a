"""ReSkin end to end: pty -> daemon -> ZeroMQ -> subscriber.

Run:  .venv/bin/python bench/bench_reskin_e2e.py [--seconds 30] [--rate 20000] [--latency-seconds 60]

Three processes, as on the rig: a *writer* (the board: real recorded frames
into a pty's master, paced), the *daemon* (``ReskinDaemon`` with the serial
backend on the pty's slave, publishing on 127.0.0.1) and this process as the
*subscriber*.

1. Throughput: ``--rate`` frames/s for ``--seconds``; every frame must
   arrive (subscriber's frame count == frames written, no seq gap); the
   daemon's CPU share is read from /proc.
2. Latency at 400 Hz for ``--latency-seconds``: per reading, subscriber
   receive time minus the writer's timestamp just before it wrote that
   frame (CLOCK_MONOTONIC is system-wide), p50 / p99 / max; and minus the
   reading's own ``t_mono`` (its arrival in the daemon).  The daemon's CPU
   share over the phase (``/proc``, utime + stime) and per thread (user and
   system time), with each thread's context switches a reading (mostly wake-ups: one per message is
   the least the device thread and ZeroMQ's I/O thread can do); the CPU a message and a reading
   (µs), and the readings a message (1.00 on an idle machine: each reading goes out alone).

The last two lines are issue 9's targets, with the load average over the
400 Hz phase: daemon CPU at 400 Hz <= 5 % of a core, p99 arrival ->
subscriber <= 2 ms on an idle machine.  CPU seconds are steadier than wall
latencies on a loaded machine (a reading waits for a core); the p99 is only
meaningful with the load average well under the core count.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tty
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from hw_daemons.reskin.framing import FRAME_BYTES, encode_binary  # noqa: E402
from hw_daemons.ports import free_port  # noqa: E402
from hw_daemons.streams import Subscriber  # noqa: E402

DATA = REPO.parent / "shared" / "data" / "reskin_indentation_real.npz"
CLK_TCK = os.sysconf("SC_CLK_TCK")


def serve_daemon(path: str, pub: str, cmd: str) -> None:
    """The daemon process: serial backend on ``path`` until SIGTERM."""
    from hw_daemons.reskin.daemon import ReskinDaemon
    from hw_daemons.reskin.driver import ReskinSerial

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    d = ReskinDaemon(ReskinSerial(path, timeout=0.005), pub, cmd)
    d.start()
    threads = {t.name: t.native_id for t in d._threads}
    print("ready", json.dumps(threads), flush=True)
    stop.wait()
    d.stop()


def write_frames(master: int, data: bytes, rate: float, seconds: float, per_write: int, out: str) -> None:
    """The writer process: ``per_write`` frames at a time, paced to ``rate``; saves write times."""
    n_frames = int(rate * seconds)
    n_writes = n_frames // per_write
    chunk = per_write * FRAME_BYTES
    n_chunks = len(data) // chunk
    period = per_write / rate
    times = np.empty(n_writes)
    t0 = time.monotonic() + 0.05
    for k in range(n_writes):
        due = t0 + k * period
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        j = k % n_chunks
        times[k] = time.monotonic()
        view = memoryview(data)[j * chunk : (j + 1) * chunk]
        while len(view):
            view = view[os.write(master, view) :]
    np.save(out, times)


def cpu_times(pid: int, tid: int | None = None) -> tuple[float, float]:
    """User and system CPU seconds of a process (or one of its threads)."""
    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    with open(path) as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return int(fields[11]) / CLK_TCK, int(fields[12]) / CLK_TCK  # utime, stime


def cpu_seconds(pid: int, tid: int | None = None) -> float:
    return sum(cpu_times(pid, tid))


def thread_cpu(pid: int, named: dict[str, int]) -> dict[str, tuple[float, float, int]]:
    """User and system CPU seconds and context switches (wake-ups, mostly) per thread of the
    daemon: its own threads by name, ZeroMQ's by the OS name, the rest together."""
    out = {}
    by_tid = {tid: name for name, tid in named.items()}
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/comm") as f:
            comm = f.read().strip()
        with open(f"/proc/{pid}/task/{tid}/status") as f:
            switches = sum(int(line.split()[1]) for line in f if "ctxt_switches" in line)   # voluntary + not
        name = by_tid.get(int(tid), comm if comm.startswith("ZMQ") else "main+other")
        user, system = cpu_times(pid, int(tid))
        u, s, sw = out.get(name, (0.0, 0.0, 0))
        out[name] = (u + user, s + system, sw + switches)
    return out


def run_phase(data: bytes, rate: float, seconds: float, per_write: int) -> dict:
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    path = os.ttyname(slave)
    pub, cmd = f"tcp://127.0.0.1:{free_port()}", f"tcp://127.0.0.1:{free_port()}"
    daemon = subprocess.Popen(
        [sys.executable, __file__, "--serve-daemon", path, pub, cmd],
        stdout=subprocess.PIPE, text=True, cwd=REPO,
    )
    sub = Subscriber(pub, ["reskin", "hb.reskin"])
    tmp = tempfile.mkdtemp(prefix="reskin_e2e_")
    times_file = os.path.join(tmp, "write_times.npy")
    try:
        word, _, names = daemon.stdout.readline().strip().partition(" ")
        assert word == "ready"
        named = json.loads(names)
        live_by = time.monotonic() + 30   # the subscription is live once a heartbeat comes through
        while (m := sub.recv(timeout=1.0)) is None or m.topic != "hb.reskin":
            if time.monotonic() > live_by:   # e.g. a daemon of another stream version: every message malformed
                raise SystemExit(f"no heartbeat from the daemon in 30 s ({sub.malformed} malformed messages;"
                                 f" last: {sub.last_error})")
        writer = multiprocessing.get_context("fork").Process(
            target=write_frames, args=(master, data, rate, seconds, per_write, times_file))
        cpu0, wall0 = cpu_seconds(daemon.pid), time.monotonic()
        threads0 = thread_cpu(daemon.pid, named)
        writer.start()
        n_expected = (int(rate * seconds) // per_write) * per_write
        got, recv_t, first_idx, counts, t_mono_last, hb = 0, [], [], [], [], None
        idle_deadline = time.monotonic() + seconds + 10
        while got < n_expected and time.monotonic() < idle_deadline:
            m = sub.recv(timeout=0.5)
            if m is None:
                continue
            if m.topic == "hb.reskin":
                hb = m.fields
                continue
            now = time.monotonic()
            n = m.fields["n"]
            got += n
            recv_t.append(now)
            first_idx.append(m.fields["first_index"])
            counts.append(n)
            t_mono_last.append(m.arrays["t_mono"])
        wall = time.monotonic() - wall0
        cpu = cpu_seconds(daemon.pid) - cpu0
        threads = {k: tuple(b - a for a, b in zip(threads0.get(k, (0.0, 0.0, 0)), now))
                   for k, now in thread_cpu(daemon.pid, named).items()}
        writer.join(timeout=10)
        write_times = np.load(times_file)
        # final heartbeat with the daemon's counters
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline:
            m = sub.recv(timeout=0.6)
            if m is not None and m.topic == "hb.reskin":
                hb = m.fields
                break
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=10)
        sub_missed = sub.missed
        sub.close()
        os.close(master)
        os.close(slave)
    # per-reading latencies: reading i was written with write k = i // per_write
    idx = np.concatenate([np.arange(f, f + n) for f, n in zip(first_idx, counts)]) if counts else np.empty(0, int)
    recv = np.repeat(recv_t, counts)
    arrival = np.concatenate(t_mono_last) if counts else np.empty(0)
    keep = (idx // per_write) < len(write_times)
    lat_writer = recv[keep] - write_times[idx[keep] // per_write]
    lat_daemon = recv - arrival
    return {
        "written": n_expected, "received": got, "missed_messages": sub_missed, "messages": len(counts),
        "wall_s": wall, "cpu_share": cpu / wall, "threads": threads, "heartbeat": hb,
        "lat_writer": lat_writer, "lat_daemon": lat_daemon,
    }


def pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) * 1e3 if len(a) else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="throughput phase duration")
    ap.add_argument("--rate", type=float, default=20000.0, help="throughput phase frames/s")
    ap.add_argument("--latency-seconds", type=float, default=60.0, help="400 Hz phase (latency and CPU) duration")
    ap.add_argument("--serve-daemon", nargs=3, metavar=("PATH", "PUB", "CMD"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.serve_daemon:
        serve_daemon(*args.serve_daemon)
        return 0

    data = encode_binary(np.load(DATA)["reskin"])
    r = run_phase(data, args.rate, args.seconds, per_write=50)
    hb = r["heartbeat"] or {}
    print(f"throughput: {args.rate:,.0f} frames/s for {args.seconds:g} s -> written {r['written']:,}, "
          f"received {r['received']:,} in {r['messages']:,} messages, seq gaps missed {r['missed_messages']}, "
          f"daemon drops {hb.get('drops')}, parse_errors {hb.get('parse_errors')}")
    print(f"  received rate {r['received'] / r['wall_s']:,.0f} frames/s, daemon CPU {100 * r['cpu_share']:.0f} % of a core")
    ok = r["received"] == r["written"] and r["missed_messages"] == 0
    load0 = os.getloadavg()[0]
    r = run_phase(data, 400.0, args.latency_seconds, per_write=1)
    load1 = os.getloadavg()[0]
    lw, ld = r["lat_writer"][100:], r["lat_daemon"][100:]  # skip the lock-on
    print(f"latency at 400 Hz ({len(lw):,} readings): writer -> subscriber p50 {pct(lw, 50):.2f} ms, "
          f"p99 {pct(lw, 99):.2f} ms, max {pct(lw, 100):.2f} ms")
    print(f"  daemon arrival (t_mono) -> subscriber p50 {pct(ld, 50):.2f} ms, p99 {pct(ld, 99):.2f} ms; "
          f"daemon CPU {100 * r['cpu_share']:.0f} % of a core; received {r['received']:,}/{r['written']:,}, "
          f"missed {r['missed_messages']}")
    n, wall = max(r["received"], 1), r["wall_s"]
    # idle, every reading is a message of its own; under load several wait and share one
    by_thread = {k: 1e6 * (u + s) / n for k, (u, s, _) in r["threads"].items()}
    print(f"  daemon CPU a message {1e6 * r['cpu_share'] * wall / max(r['messages'], 1):.0f} us, "
          f"{n / max(r['messages'], 1):.2f} readings a message; CPU a reading {1e6 * r['cpu_share'] * wall / n:.0f} us "
          f"(reskin-device {by_thread.get('reskin-device', 0):.0f}, ZeroMQ I/O "
          f"{sum(v for k, v in by_thread.items() if k.startswith('ZMQ')):.0f})")
    print("  daemon CPU by thread, % of a core (user + system; context switches a reading): " + ", ".join(
        f"{k} {100 * (u + s) / wall:.1f} ({100 * u / wall:.1f} + {100 * s / wall:.1f}; {sw / n:.2f})"
        for k, (u, s, sw) in sorted(r["threads"].items()) if u + s or sw))
    ok = ok and r["received"] == r["written"] and r["missed_messages"] == 0
    print("PASS: no frame lost" if ok else "FAIL: frames lost")
    load = f"load average {load0:.1f} -> {load1:.1f} on {os.cpu_count()} cores, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    print(f"target daemon CPU at 400 Hz <= 5 % of a core: {100 * r['cpu_share']:.1f} % over {r['wall_s']:.0f} s ({load})")
    print(f"target p99 arrival -> subscriber <= 2 ms (idle machine): {pct(ld, 99):.2f} ms (p50 {pct(ld, 50):.2f} ms)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
