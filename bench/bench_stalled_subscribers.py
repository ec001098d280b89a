"""Subscribers that never read: the daemons' memory stays bounded, the readers that read lose nothing.

Run:  .venv/bin/python bench/bench_stalled_subscribers.py [--stalled 5] [--seconds 60]

``singulate daemons --sim`` streams (ReSkin at 400 readings/s, arm, gripper,
camera); ``--stalled`` SUB sockets connect to every stream and never read for
``--seconds``, while one live subscriber reads the ``reskin`` stream. The
daemons process's RSS is sampled every 5 s, then 10 s after the stalled ones
closed. Figures: RSS at start / at the end of the stall / after the close, the
growth rate over the second half of the stall (target: ~0, the high-water
marks bound each queue), and the live subscriber's missed messages (target: 0).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zmq

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from hw_daemons.config import load_config  # noqa: E402
from hw_daemons.ports import free_base_port  # noqa: E402
from hw_daemons.streams import Subscriber  # noqa: E402

DAEMONS = ("reskin", "franka", "delta", "camera", "world")


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stalled", type=int, default=5, help="subscribers that never read")
    ap.add_argument("--seconds", type=float, default=60.0, help="how long they stall")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_stalled_") as tmp:
        cfg_path = Path(tmp) / "c.toml"
        cfg_path.write_text(f"[network]\nbase_port = {free_base_port()}\n")
        cfg = load_config(cfg_path, sim=True)
        names = [n for n in DAEMONS if n in cfg.reachable_daemons]
        proc = subprocess.Popen([sys.executable, "-m", "station.cli", "daemons", "--sim", "--config", str(cfg_path)],
                                cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        live = Subscriber(cfg.endpoint("reskin", "pub"), ["reskin"])
        ctx = zmq.Context()
        stalled = []
        try:
            while live.recv(timeout=1.0) is None:
                if proc.poll() is not None:
                    raise SystemExit("the daemons did not start")
            for _ in range(args.stalled):
                s = ctx.socket(zmq.SUB)
                s.setsockopt(zmq.RCVHWM, 10)   # the reader's own queue small: the daemon's side is measured
                s.setsockopt(zmq.RCVBUF, 4096)
                s.setsockopt(zmq.SUBSCRIBE, b"")
                for n in names:
                    s.connect(cfg.endpoint(n, "pub"))
                stalled.append(s)
            t0 = time.monotonic()
            samples = [(0.0, rss_mb(proc.pid))]
            next_sample = t0 + 5
            received = 0
            while time.monotonic() - t0 < args.seconds:
                msg = live.recv(timeout=0.2)
                if msg is not None:
                    received += int(msg.fields.get("n", 0))
                if time.monotonic() >= next_sample:
                    samples.append((time.monotonic() - t0, rss_mb(proc.pid)))
                    next_sample += 5
            for s in stalled:
                s.close(0)
            t_close = time.monotonic()
            while time.monotonic() - t_close < 10:
                msg = live.recv(timeout=0.2)
                if msg is not None:
                    received += int(msg.fields.get("n", 0))
            after = rss_mb(proc.pid)
        finally:
            proc.terminate()
            proc.wait(15)
            ctx.term()
        half = [s for s in samples if s[0] >= args.seconds / 2]
        rate = (half[-1][1] - half[0][1]) / max(1e-9, half[-1][0] - half[0][0]) if len(half) > 1 else float("nan")
        print(f"{args.stalled} stalled subscribers for {args.seconds:g} s: daemons RSS {samples[0][1]:.1f} MB at the"
              f" start, {samples[-1][1]:.1f} MB at the end, {after:.1f} MB 10 s after they closed;"
              f" growth over the second half {rate:.3f} MB/s")
        print("  RSS samples (s, MB): " + ", ".join(f"{t:.0f}: {m:.1f}" for t, m in samples))
        print(f"  live subscriber: {received:,} readings, missed {live.missed} messages in {live.gaps} gaps")
        live.close()
        ok = live.missed == 0 and rate < 0.05
        print("PASS" if ok else "FAIL: memory grew or the live subscriber missed messages")
        return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
