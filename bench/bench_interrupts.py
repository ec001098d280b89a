"""How fast the demo's daemons follow a killed parent (target: gone and ports free within 2 s).

Each run starts ``singulate daemons --sim --parent-pid P`` under a small parent
process P (as ``singulate demo`` does), waits until every heartbeat is heard,
SIGKILLs the parent and measures, from the kill, when the daemons' process
has exited and when all their ports can be bound again. Prints the median
and the worst of ``--runs`` runs, with the machine, date and load.

Usage::

    .venv/bin/python bench/bench_interrupts.py --runs 5
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

PARENT = """
import subprocess, sys, time
child = subprocess.Popen([sys.executable, "-m", "station.cli", "daemons", "--sim", "--config", sys.argv[1],
                          "--parent-pid", str(__import__("os").getpid())],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
print(child.pid, flush=True)
time.sleep(3600)
"""


def _gone(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.split(")")[-1].split()[0] == "Z"


def one_run(work: Path) -> dict:
    from hw_daemons.config import load_config
    from hw_daemons.ports import free_base_port, port_free
    from station.rig_daemons import DaemonRig

    base = free_base_port()
    path = work / f"bench-{base}.toml"
    path.write_text(f"[network]\nbase_port = {base}\n")
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(path)], cwd=REPO,
                              stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    config = load_config(path, sim=True)
    with DaemonRig(config, simulated=True) as rig:
        missing = rig.wait_ready(60.0)
    if missing:
        parent.kill()
        raise RuntimeError(f"daemons did not come up: {missing}")
    ports = [base + i for i in range(10)]
    t0 = time.monotonic()
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    exited = freed = None
    while time.monotonic() - t0 < 30:
        now = time.monotonic() - t0
        if exited is None and _gone(child):
            exited = now
        if freed is None and all(port_free(p) for p in ports):
            freed = now
        if exited is not None and freed is not None:
            break
        time.sleep(0.01)
    return {"exited_s": exited, "ports_free_s": freed}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-interrupts-") as tmp:
        runs = [one_run(Path(tmp)) for _ in range(args.runs)]
    exited = [r["exited_s"] for r in runs if r["exited_s"] is not None]
    freed = [r["ports_free_s"] for r in runs if r["ports_free_s"] is not None]
    result = {
        "runs": args.runs,
        "daemons_exited_median_s": round(statistics.median(exited), 3) if exited else None,
        "daemons_exited_worst_s": round(max(exited), 3) if exited else None,
        "ports_free_median_s": round(statistics.median(freed), 3) if freed else None,
        "ports_free_worst_s": round(max(freed), 3) if freed else None,
        "never_exited": args.runs - len(exited),
        "machine": f"{platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
                   f"Python {platform.python_version()}",
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "load_1min": round(os.getloadavg()[0], 2),
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for k, v in result.items():
            print(f"{k:>26}: {v}")
    return 0 if result["never_exited"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
