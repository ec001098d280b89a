"""The daemons' I/O: CPU at 400 Hz, and an emergency stop while flooded with requests.

Run:  .venv/bin/python bench/bench_daemon_io.py [--seconds 30] [--stops 20] [--flooders 4]

1. CPU: ``singulate daemons --sim`` (ReSkin at 400 readings/s, arm stream at
   100 Hz, gripper 20 Hz, world) with one subscriber on every stream; the
   daemons process's CPU share over ``--seconds`` from /proc, per thread
   (ZeroMQ's own I/O threads apart).
2. Stop under flood: ``--flooders`` processes send requests to the arm's
   command socket as fast as it answers (garbage, ``status``, ``move`` that
   gets ``busy``, a request nested 1000 deep, int keys) while a slow ``move``
   runs; then ``stop`` is sent on a client of its own and timed from send to
   reply. The daemon calls the arm's stop before it replies, so the reply's
   time bounds when the stop reached the arm. Repeated ``--stops`` times
   (``recover``, a new move, flood, stop). Target: every stop within 50 ms.

Prints one line per figure; docs/reliability.md ("Command path") and
docs/benchmarks.md quote them.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from hw_daemons.commands import CommandClient  # noqa: E402
from hw_daemons.config import load_config  # noqa: E402
from hw_daemons.ports import free_base_port  # noqa: E402
from hw_daemons.streams import Subscriber  # noqa: E402

CLK_TCK = os.sysconf("SC_CLK_TCK")


def proc_cpu(pid: int) -> dict[str, float]:
    """CPU seconds of a process: total, and per thread name (daemons name theirs, e.g. reskin-device)."""
    out = {"total": 0.0}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                rest = f.read().rsplit(")", 1)
            comm = rest[0].split("(", 1)[1]
        except OSError:
            continue
        fields = rest[1].split()
        cpu = (int(fields[11]) + int(fields[12])) / CLK_TCK
        out["total"] += cpu
        out[comm] = out.get(comm, 0.0) + cpu
    return out


def start_daemons(tmp: Path) -> tuple[subprocess.Popen, object]:
    base = free_base_port()
    cfg_path = tmp / "bench.toml"
    cfg_path.write_text(f"[network]\nbase_port = {base}\n[daemons.franka]\nsim_max_velocity = 0.05\n")
    proc = subprocess.Popen([sys.executable, "-m", "station.cli", "daemons", "--sim", "--config", str(cfg_path)],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    cfg = load_config(cfg_path, sim=True)
    names = ["reskin", "franka", "delta", "world"]
    with Subscriber([cfg.endpoint(n, "pub") for n in names], [], prefix_topics=["hb."]) as sub:
        seen, deadline = set(), time.monotonic() + 30
        while seen != set(names) and time.monotonic() < deadline:
            m = sub.recv(timeout=1)
            if m is not None:
                seen.add(m.topic[3:])
    if seen != set(names):
        proc.kill()
        raise SystemExit(f"daemons did not come up (heard {sorted(seen)})")
    return proc, cfg


def measure_cpu(proc, cfg, seconds: float) -> dict:
    topics = ["reskin", "arm", "gripper", "world"]
    with Subscriber([cfg.endpoint(n, "pub") for n in ("reskin", "franka", "delta", "world")], topics,
                    prefix_topics=["hb."]) as sub:
        time.sleep(1.0)
        c0, t0 = proc_cpu(proc.pid), time.monotonic()
        readings = 0
        while time.monotonic() - t0 < seconds:
            m = sub.recv(timeout=0.5)
            if m is not None and m.topic == "reskin":
                readings += int(m.fields.get("n", 0))
        wall = time.monotonic() - t0
        c1 = proc_cpu(proc.pid)
        return {"wall": wall, "readings_per_s": readings / wall, "missed": sub.missed,
                **{k: (v - c0.get(k, 0.0)) / wall for k, v in c1.items()}}


def flood(endpoint: str, stop_at: float, counter) -> None:
    """One flooder process: requests as fast as the daemon answers them (DEALER, many in flight)."""
    import msgpack
    import zmq

    def nested(rid: str) -> bytes:  # msgpack's packer stops at 512 levels: by hand
        return (b"\x84" + b"".join(map(msgpack.packb, ("v", 1, "id", rid, "cmd", "move", "args")))
                + b"\x81" + msgpack.packb("dx") + b"\x91" * 1000 + b"\x00")

    bodies = [  # each with its own id, so no reply memory answers for the daemon
        lambda rid: b"\xc1garbage",
        lambda rid: msgpack.packb({"v": 1, "id": rid, "cmd": "status"}),
        lambda rid: msgpack.packb({"v": 1, "id": rid, "cmd": "move", "args": {"dz": -0.001}}),
        lambda rid: msgpack.packb({"v": 1, "id": rid, "cmd": "ping", "args": {1: 0, "a": 0}}, strict_types=False),
        nested,
    ]
    tag = os.getpid()
    s = zmq.Context().socket(zmq.DEALER)
    s.setsockopt(zmq.LINGER, 0)
    s.setsockopt(zmq.RCVHWM, 0)
    s.connect(endpoint)
    sent = got = 0
    while time.monotonic() < stop_at:
        while sent - got < 32:  # keep 32 requests in flight
            s.send_multipart([b"", bodies[sent % len(bodies)](f"f{tag}-{sent}")])
            sent += 1
        if s.poll(100):
            while True:
                try:
                    s.recv_multipart(zmq.NOBLOCK)
                    got += 1
                except zmq.Again:
                    break
    with counter.get_lock():
        counter.value += got
    s.close(0)


def call_when_free(client, cmd: str, **args) -> dict:
    """``cmd``, asked again while the arm answers ``busy`` (the flood's last requests drain)."""
    from hw_daemons.commands import CommandFailed

    deadline = time.monotonic() + 10
    while True:
        try:
            return client.call(cmd, **args)
        except CommandFailed as exc:
            if exc.code != "busy" or time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def measure_stops(cfg, stops: int, flooders: int, flood_s: float) -> dict:
    endpoint = cfg.endpoint("franka", "cmd")
    ctx = multiprocessing.get_context("fork")
    latencies, answered, completed_moves = [], 0, 0
    with CommandClient(endpoint, timeout=5.0, retries=1, name="franka") as c, \
            CommandClient(endpoint, timeout=5.0, retries=1, name="franka-stop") as stopper:
        for _ in range(stops):
            call_when_free(c, "recover")
            call_when_free(c, "start_pose")
            result = {}
            mover = threading.Thread(target=lambda: result.update(c.call("move", dz=-0.1, speed=0.1, timeout=30)))
            mover.start()
            time.sleep(0.1)
            counter = ctx.Value("q", 0)
            stop_at = time.monotonic() + flood_s + 1.0
            procs = [ctx.Process(target=flood, args=(endpoint, stop_at, counter)) for _ in range(flooders)]
            for p in procs:
                p.start()
            time.sleep(flood_s)  # the flood is at full rate
            t0 = time.monotonic()
            reply = stopper.call("stop")
            latencies.append(time.monotonic() - t0)
            for p in procs:
                p.join()
            answered += counter.value
            mover.join(30)
            completed_moves += bool(result.get("completed"))
            assert reply.get("state") == "stopped", reply
        call_when_free(c, "recover")
    lat = np.array(latencies) * 1e3
    return {"p50": float(np.median(lat)), "max": float(lat.max()), "n": len(lat),
            "flood_replies_per_s": answered / (stops * (flood_s + 1.0)), "completed_moves": completed_moves}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="CPU measurement window")
    ap.add_argument("--stops", type=int, default=20, help="stops under flood")
    ap.add_argument("--flooders", type=int, default=4, help="processes flooding the arm's command socket")
    ap.add_argument("--flood-seconds", type=float, default=1.0, help="flood before each stop")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_daemon_io_") as tmp:
        proc, cfg = start_daemons(Path(tmp))
        try:
            r = measure_cpu(proc, cfg, args.seconds)
            print(f"daemons --sim at {r['readings_per_s']:.0f} readings/s for {r['wall']:.0f} s: "
                  f"process CPU {100 * r['total']:.1f} % of a core, missed {r['missed']}")
            threads = sorted((k, v) for k, v in r.items() if k not in ("wall", "readings_per_s", "missed", "total"))
            print("  by thread: " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in threads if v >= 0.0005))
            s = measure_stops(cfg, args.stops, args.flooders, args.flood_seconds)
            print(f"stop under a flood of {args.flooders} clients ({s['flood_replies_per_s']:.0f} replies/s to them) "
                  f"while a move runs, {s['n']} stops: send -> reply p50 {s['p50']:.1f} ms, max {s['max']:.1f} ms; "
                  f"moves completed despite the stop: {s['completed_moves']}")
            ok = s["max"] <= 50.0 and s["completed_moves"] == 0
        finally:
            proc.terminate()
            proc.wait(15)
    print("PASS" if ok else "FAIL: a stop took over 50 ms or a move went on")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
