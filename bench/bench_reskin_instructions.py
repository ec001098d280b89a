"""Instructions a reading of the ReSkin daemon at 400 Hz, counted by callgrind: a figure the load can't move.

Run:  .venv/bin/python bench/bench_reskin_instructions.py [--readings 500 2500]

The CPU share of bench/bench_reskin_e2e.py depends on the machine's load (a
loaded machine batches readings; a cold one runs slower), so each step on the
daemon's 400 Hz path is judged by its instructions too. This script runs, under
``valgrind --tool=callgrind``, a warm loop of the daemon's own work: write one
recorded frame into a pty, ``ReskinDaemon.poll()`` once (read, decode,
timestamp, publish over TCP to a subscriber in another process, which
callgrind does not count). All threads of the daemon's process are counted,
ZeroMQ's I/O thread included; the kernel's work (system calls, wake-ups) is
not. The loop is run for two numbers of readings, and the difference divided
by the difference of readings is the figure: start-up and imports cancel out.

The last line is the figure: ``instructions a reading: N``. Needs valgrind
(``apt-get install valgrind``); takes 3-5 minutes (callgrind runs ~50x slower).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tty
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

DATA = REPO.parent / "shared" / "data" / "reskin_indentation_real.npz"

SUBSCRIBER = """
import sys, zmq
s = zmq.Context().socket(zmq.SUB)
s.setsockopt(zmq.SUBSCRIBE, b"reskin")
s.setsockopt(zmq.RCVHWM, 0)
s.connect(sys.argv[1])
print("up", flush=True)
while s.poll(3000):
    s.recv_multipart()
"""


def warm_loop(n: int) -> None:
    """The loop callgrind counts: ``n`` readings through a daemon, one frame a poll."""
    import numpy as np

    from hw_daemons.ports import free_port
    from hw_daemons.reskin.daemon import ReskinDaemon
    from hw_daemons.reskin.driver import ReskinSerial
    from hw_daemons.reskin.framing import FRAME_BYTES, encode_binary
    from hw_daemons.streams import Publisher

    data = encode_binary(np.load(DATA)["reskin"])
    frames = [data[i * FRAME_BYTES:(i + 1) * FRAME_BYTES] for i in range(len(data) // FRAME_BYTES)]
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    pub = f"tcp://127.0.0.1:{free_port()}"
    d = ReskinDaemon(ReskinSerial(os.ttyname(slave), timeout=0.005), pub, f"tcp://127.0.0.1:{free_port()}")
    d.pub = Publisher(pub, "reskin")   # the daemon's stream without its threads: only poll() runs
    d.open()
    # exec'd, so callgrind (which does not trace children) leaves it alone
    sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, pub], stdout=subprocess.PIPE, text=True)
    sub.stdout.readline()
    time.sleep(0.5)
    for k in range(n):
        os.write(master, frames[k % len(frames)])
        d.poll()
        if k % 16 == 15:
            time.sleep(0.0005)   # the subscriber keeps up: no queue grows
    d.pub.close()
    sub.wait(timeout=30)
    if d.counters["frames"] != n:
        raise SystemExit(f"the daemon read {d.counters['frames']} of {n} readings")


def instructions(n: int, out_dir: str) -> int:
    out = os.path.join(out_dir, f"callgrind.{n}")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")   # no BLAS threads in the count
    subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", sys.executable, __file__,
                    "--loop", str(n)], cwd=REPO, env=env, check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    with open(out) as f:
        for line in f:
            if m := re.match(r"(summary|totals):\s+(\d+)", line):
                return int(m.group(2))
    raise SystemExit(f"no instruction total in {out}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--readings", type=int, nargs=2, default=(500, 2500), metavar=("N1", "N2"),
                    help="the two loop lengths (default 500 2500)")
    ap.add_argument("--loop", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.loop is not None:
        warm_loop(args.loop)
        return 0
    if shutil.which("valgrind") is None:
        raise SystemExit("needs valgrind (apt-get install valgrind)")
    n1, n2 = args.readings
    with tempfile.TemporaryDirectory(prefix="reskin_ir_") as tmp:
        i1, i2 = instructions(n1, tmp), instructions(n2, tmp)
    print(f"{n1:,} readings: {i1:,} instructions; {n2:,} readings: {i2:,}")
    print(f"instructions a reading: {(i2 - i1) / (n2 - n1):,.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
