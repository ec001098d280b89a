"""Soak: the simulated rig as on a lab PC for an hour -- memory flat, nothing missed, every trial logged.

Three processes, as in the lab:

- the daemons: ``singulate daemons --sim`` (ReSkin at 400 Hz, Franka, Delta,
  camera, world), started as ``singulate demo`` starts them
  (``station.launch.DaemonProcess``, real-time clock);
- the station: this file with ``--station``, one process for the whole run:
  one ``DaemonRig`` (its recorder thread receives every reading) and
  ``station.headless.run_headless`` -- what ``singulate station --headless
  --auto-judge`` runs -- experiment after experiment, each in a new session,
  judged from the simulator's ground truth. Without ``--model`` the first one
  collects the bootstrap episodes over the wire and trains the classifier;
- this supervisor: every ``--sample-s`` it samples each process (RSS, CPU,
  open fds, threads), the station's counters (readings received and missed,
  daemons seen not alive), the daemons' heartbeats on a subscriber of its own
  (missed = gaps in their ``seq``, late = more than two periods apart, the
  state every daemon reports) and the session logs (records, bytes, trials).

At the end it stops both, runs ``singulate analysis summary --json`` on the
logs (every record read, ``Problems: 0``), prints a table and a verdict
(exit 0 only if every check passed):

- memory flat: slope of each process's RSS over the last 3/4 of the run, MB/h
  (judged only for runs of 10 minutes or more),
- nothing missed: station readings missed 0 (gaps in the readings' index and
  the messages' ``seq``; received vs published is shown), no heartbeat missed
  or late, every daemon alive in the station's eyes throughout,
- no thread died: every heartbeat's state ``running``, the recorder thread
  alive, both processes exit 0,
- every trial logged: each trial started has its outcome (or its
  ``trial_interrupted``), the summary reads every record with no problem.

Usage (from the repo root)::

    nice -n 5 .venv/bin/python bench/soak.py                    # 60 minutes
    .venv/bin/python bench/soak.py --minutes 0.4 --sample-s 5 --model models/tactile_knn.skops
    .venv/bin/python bench/soak.py --report WORK/soak.json        # a finished run's table again (WORK: the folder it printed)

Figures: docs/reliability.md, "Soak", and docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:   # run as a script from a checkout
    sys.path.insert(0, str(REPO))

FLAT_MB_PER_H = 5.0        # |RSS slope| at most this over the last 3/4: "flat"
JUDGE_MEMORY_AFTER_S = 600  # shorter runs say nothing about a slope
CLK_TCK = os.sysconf("SC_CLK_TCK")


# ------------------------------------------------------------------ the station process

def station_main(args) -> int:
    """The station: one rig, ``run_headless`` experiment after experiment until ``--until-s``."""
    from hw_daemons.config import load_config
    from hw_daemons.world.cloth import CLOTHS
    from station.headless import HeadlessError, run_headless
    from station.interrupts import Interrupted, Interrupts
    from station.memory import start_returning_free_memory
    from station.rig_daemons import DaemonRig

    start_returning_free_memory()     # as `singulate station` does (station/cli.py)
    config = load_config(args.config, sim=True)
    rig = DaemonRig(config, simulated=True)
    watch = _StationWatch(rig, Path(args.status))
    watch.start()
    end = time.monotonic() + args.until_s
    cloths, ks = list(CLOTHS), (1, 2)
    code = 0
    with Interrupts() as interrupts:
        i = 0
        try:
            while time.monotonic() < end and not interrupts.received:
                cloth, k = cloths[i % len(cloths)], ks[(i // len(cloths)) % len(ks)]
                watch.phase = f"experiment {i + 1}: k = {k}, {cloth}"
                table = run_headless(config, target_ks=[k], cloths=[cloth], methods=args.methods,
                                     trials_per_method=args.trials, seed=args.seed + i,
                                     auto_judge=True, logs_dir=args.logs, models_dir=args.models,
                                     model_path=args.model, operator="soak", rig=rig,
                                     say=watch.say, interrupts=interrupts)
                watch.experiments.append({"cloth": cloth, "k": k, "finished": table is not None})
                if table is None:       # stopped early: a daemon stayed gone, or the E-STOP
                    watch.errors.append(f"experiment {i + 1} stopped early")
                    code = 3
                    break
                i += 1
        except (HeadlessError, Interrupted) as exc:
            watch.errors.append(f"{type(exc).__name__}: {exc}")
            code = 3
        except Exception as exc:       # say it in the status: the supervisor reports it
            watch.errors.append(f"{type(exc).__name__}: {exc}")
            code = 4
    watch.phase = "done"
    watch.stop()
    rig.close()
    if interrupts.received:
        return interrupts.report("soak station")
    return code


class _StationWatch:
    """The station's counters, written to a JSON file every second for the supervisor."""

    def __init__(self, rig, path: Path):
        self.rig, self.path = rig, path
        self.phase = "starting"
        self.experiments: list[dict] = []
        self.errors: list[str] = []
        self.lines = 0
        self.last_line = ""
        self.not_alive: dict[str, int] = {}   # 4 Hz looks at the rig's liveness, per daemon
        self.not_alive_at: list[tuple] = []   # (UTC, daemon, liveness, heartbeat age): the first 100
        self.skew: list[int] = []             # min, max of (daemon's reading index - readings received)
        self.looks = 0
        self.recorder_dead_looks = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-watch", daemon=True)

    def say(self, text: str) -> None:
        self.lines += 1
        self.last_line = text
        print(text, file=sys.stderr, flush=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self._write()

    def _run(self) -> None:
        n = 0
        while not self._stop.wait(0.25):
            health = self.rig.health()
            if not self.looks and not all(d.liveness == "alive" for d in health):
                continue    # not yet connected: counted from the first look with every daemon alive
            self.looks += 1
            for d in health:
                if d.liveness != "alive":
                    self.not_alive[d.name] = self.not_alive.get(d.name, 0) + 1
                    if len(self.not_alive_at) < 100:
                        self.not_alive_at.append((_utc(), d.name, d.liveness, d.detail.get("age_s")))
            self._note_skew()
            thread = self.rig.recorder._thread
            if thread is None or not thread.is_alive():
                self.recorder_dead_looks += 1
            n += 1
            if n % 4 == 0:
                self._write()

    def _note_skew(self) -> None:
        """What the skin daemon says it published minus what the recorder got: constant (up to
        one heartbeat's worth of readings) when no reading is lost uncounted."""
        skin = self.rig.liveness.daemons.get("reskin")
        index = (skin.status or {}).get("index") if skin else None
        received = self.rig.recorder.received + self.rig.recorder.missed
        if isinstance(index, int) and received:
            d = index - received
            self.skew = [min(self.skew[0], d), max(self.skew[1], d)] if self.skew else [d, d]

    def _write(self) -> None:
        rec = self.rig.recorder
        sub = rec.subscriber
        skin = (self.rig.liveness.daemons.get("reskin").status or {}) if "reskin" in self.rig.liveness.daemons else {}
        thread = rec._thread
        state = {
            "t_wall": time.time(), "phase": self.phase, "experiments": self.experiments,
            "errors": self.errors, "say_lines": self.lines, "last_line": self.last_line[:200],
            "readings_received": rec.received, "readings_missed": rec.missed,
            "malformed": rec.malformed + sub.malformed + self.rig.liveness.malformed,
            "messages_missed": sub.missed, "last_error": rec.last_error,
            "recorder_alive": bool(thread is not None and thread.is_alive()),
            "recorder_dead_looks": self.recorder_dead_looks,
            "skin_index": skin.get("index"), "looks": self.looks, "not_alive": self.not_alive,
            "not_alive_at": self.not_alive_at, "index_minus_received": self.skew,
            "threads": sorted(t.name for t in threading.enumerate()),
            "torch_imported": "torch" in sys.modules,
            "malloc": _mallinfo(),
            "camera_held": self._camera_held(),
            # full collections: garbage in reference cycles is freed only by these
            "gc_full_collections": gc.get_stats()[2]["collections"],
        }
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(state))
        os.replace(tmp, self.path)


    def _camera_held(self) -> dict | None:
        """Frames in the station's camera buffer and their MB (None without a camera)."""
        if self.rig.camera is None:
            return None
        n, size = self.rig.camera.held()
        return {"frames": n, "mb": round(size / 2**20, 1)}


def _mallinfo() -> dict | None:
    """The station's malloc figures (``station.memory.malloc_figures``) in MB."""
    from station.memory import malloc_figures

    m = malloc_figures()
    return None if m is None else {k: round(v / 2**20, 1) for k, v in m.items()}


# ------------------------------------------------------------------ the supervisor's views

def proc_sample(pid: int) -> dict | None:
    """RSS (MB), CPU seconds, threads and open fds of a process, from /proc (None once it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        rss = threads = None
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1]) / 1024
                elif line.startswith("Threads:"):
                    threads = int(line.split()[1])
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (FileNotFoundError, ProcessLookupError):
        return None
    if rss is None:     # a zombie: exited, not yet reaped
        return None
    cpu = (int(fields[11]) + int(fields[12])) / CLK_TCK   # utime + stime (fields 14, 15 of stat)
    return {"rss_mb": rss, "cpu_s": cpu, "threads": threads, "fds": fds, **native_memory(pid)}


def native_memory(pid: int) -> dict:
    """Resident MB of the process's ``[heap]`` (glibc's main malloc arena) and of its unnamed
    anonymous mappings (the other threads' arenas, large mallocs, Python's own arenas)."""
    heap = anon = 0
    name = None
    try:
        with open(f"/proc/{pid}/smaps") as f:
            for line in f:
                if line[0] in "0123456789abcdef" and "-" in line.split(" ", 1)[0]:
                    parts = line.split()
                    name = parts[5] if len(parts) > 5 else ""
                elif line.startswith("Rss:"):
                    if name == "[heap]":
                        heap += int(line.split()[1])
                    elif name == "":
                        anon += int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return {}
    return {"heap_mb": round(heap / 1024, 1), "anon_mb": round(anon / 1024, 1)}


class HeartbeatWatch:
    """The daemons' heartbeats on a subscriber of the supervisor's own (the product's ``Subscriber``).

    Per daemon: heartbeats heard, missed (gaps in ``seq``), late (arrived more
    than two periods after the one before), the longest interval, every state
    reported, and the last heartbeat's fields.
    """

    def __init__(self, config):
        from hw_daemons.streams import HEARTBEAT_PREFIX, Subscriber

        self.sub = Subscriber([config.endpoint(n, "pub") for n in config.reachable_daemons], [],
                              prefix_topics=[HEARTBEAT_PREFIX])
        self.prefix = HEARTBEAT_PREFIX
        self.daemons: dict[str, dict] = {}
        self.late_at: list[tuple] = []   # (UTC, daemon, interval s): the first 200
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="heartbeat-watch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.sub.recv(timeout=0.2)
            if msg is None:
                continue
            now = time.monotonic()
            name = msg.topic[len(self.prefix):]
            fields = dict(msg.fields or {})
            with self._lock:
                d = self.daemons.setdefault(name, {"heard": 0, "missed": 0, "late": 0, "max_gap_s": 0.0,
                                                   "states": {}, "last": {}, "_t": None, "_seq": None})
                period = fields.get("period_s") or 0.5
                if d["_t"] is not None:
                    gap = now - d["_t"]
                    d["max_gap_s"] = max(d["max_gap_s"], gap)
                    if gap > 2 * period:
                        d["late"] += 1
                        if len(self.late_at) < 200:
                            self.late_at.append((_utc(), name, round(gap, 2)))
                if d["_seq"] is not None and msg.seq > d["_seq"] + 1:
                    d["missed"] += msg.seq - d["_seq"] - 1
                d["_t"], d["_seq"] = now, msg.seq
                d["heard"] += 1
                state = str(fields.get("state"))
                d["states"][state] = d["states"].get(state, 0) + 1
                d["last"] = fields

    def snapshot(self) -> dict:
        with self._lock:
            return {name: {k: (dict(v) if isinstance(v, dict) else v) for k, v in d.items()
                           if not k.startswith("_")} for name, d in self.daemons.items()}

    def alive(self, names) -> bool:
        now = time.monotonic()
        with self._lock:
            return all(n in self.daemons and now - self.daemons[n]["_t"] < 1.5 for n in names)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sub.close()


class LogTail:
    """Records of every ``session.jsonl`` under the log folder, read as they are appended."""

    def __init__(self, logs: Path):
        self.logs = logs
        self._offsets: dict[Path, int] = {}
        self.records = 0
        self.unreadable = 0
        self.by_type: dict[str, int] = {}

    def update(self) -> None:
        from analysis.logs import decode_line

        for file in sorted(self.logs.glob("*/session.jsonl")):
            offset = self._offsets.get(file, 0)
            with open(file, "rb") as f:
                f.seek(offset)
                data = f.read()
            end = data.rfind(b"\n") + 1     # only whole lines: the writer may be mid-append
            for line in data[:end].splitlines():
                if not line.strip():
                    continue
                try:
                    rec = decode_line(line)
                except Exception:
                    self.unreadable += 1
                    continue
                self.records += 1
                t = str(rec.get("type"))
                self.by_type[t] = self.by_type.get(t, 0) + 1
            self._offsets[file] = offset + end

    @property
    def bytes(self) -> int:
        return sum(f.stat().st_size for f in self.logs.glob("*/session.jsonl"))

    def count(self, *types: str) -> int:
        return sum(self.by_type.get(t, 0) for t in types)


def load_average() -> float:
    return os.getloadavg()[0]


# ------------------------------------------------------------------ the supervisor

def supervise(args) -> dict:
    from hw_daemons.config import load_config
    from hw_daemons.ports import free_base_port
    from station.launch import DaemonProcess, write_demo_config

    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="soak-"))
    work.mkdir(parents=True, exist_ok=True)
    logs, models = work / "logs", work / "models"
    config_path = write_demo_config(work / "soak.toml", args.config, speed=1.0,
                                    base_port=args.base_port or free_base_port())
    config = load_config(config_path, sim=True)
    say = (lambda text: None) if args.quiet else (lambda text: print(text, flush=True))
    say(f"soak: {args.minutes:g} min, work folder {work}")
    samples: list[dict] = []
    result: dict = {"work": str(work), "minutes": args.minutes, "methods": list(args.methods),
                    "started_utc": _utc()}
    daemons = DaemonProcess(config_path, log_path=work / "daemons.log").start()
    hb = HeartbeatWatch(config)
    tail = LogTail(logs)
    station = None
    station_log = open(work / "station.log", "ab")
    try:
        deadline = time.monotonic() + 30.0
        while not hb.alive(config.reachable_daemons):
            if time.monotonic() > deadline or not daemons.running:
                raise SystemExit(f"soak: the daemons did not come up; see {work / 'daemons.log'}")
            time.sleep(0.2)
        cmd = [sys.executable, str(Path(__file__).resolve()), "--station", "--config", str(config_path),
               "--methods", *args.methods,
               "--status", str(work / "station.json"), "--logs", str(logs), "--models", str(models),
               "--until-s", str(args.minutes * 60), "--trials", str(args.trials), "--seed", str(args.seed)]
        if args.model:
            cmd += ["--model", str(args.model)]
        station = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=station_log, stderr=station_log,
                                   cwd=str(REPO))
        t0 = time.monotonic()
        header_said = False
        prev = {"daemons": proc_sample(daemons.proc.pid), "station": proc_sample(station.pid), "t": t0}
        # the station finishes the experiment it is in after --minutes; then it has this long
        grace_s = max(120.0, 30.0 * args.trials * len(args.methods))
        next_sample = t0 + args.sample_s
        while True:
            if station.poll() is not None or not daemons.running:
                break
            if time.monotonic() > t0 + args.minutes * 60 + grace_s:
                say("soak: the station overran its last experiment: SIGINT (the E-STOP path)")
                station.send_signal(2)
                station.wait(30)
                break
            time.sleep(min(1.0, max(0.0, next_sample - time.monotonic())))
            if time.monotonic() >= next_sample:
                next_sample += args.sample_s
                s = _sample(t0, prev, daemons.proc.pid, station.pid, work, hb, tail)
                samples.append(s)
                with open(work / "samples.jsonl", "a") as f:   # kept even if this process dies
                    f.write(json.dumps(s) + "\n")
                if not header_said:
                    say(ROW_HEADER)
                    header_said = True
                say(_row(s, samples[-2] if len(samples) > 1 else None))
        samples.append(_sample(t0, prev, daemons.proc.pid, station.pid, work, hb, tail))
        if station.poll() is None:
            station.wait(60)
        result["station_exit"] = station.returncode
    finally:
        if station is not None and station.poll() is None:
            station.kill()
            station.wait()
        station_log.close()
        hb_final = hb.snapshot()
        hb.close()
        result["daemons_exit"] = daemons.stop(timeout=10.0)
    tail.update()
    result["ended_utc"] = _utc()
    result["samples"] = samples
    result["heartbeats"] = hb_final
    result["heartbeats_late_at"] = hb.late_at
    result["station"] = _read_json(work / "station.json")
    result["log"] = {"records": tail.records, "unreadable": tail.unreadable, "by_type": tail.by_type,
                     "bytes": tail.bytes}
    result["summary"] = _summary(logs)
    result["machine"] = (f"{platform.node()}, {os.cpu_count()} cores {_cpu_model()}, "
                         f"Python {platform.python_version()}")
    result["checks"] = verdict(result)
    return result


def _sample(t0, prev, daemons_pid, station_pid, work, hb, tail) -> dict:
    now = time.monotonic()
    tail.update()
    s = {"t_s": round(now - t0, 1), "load1": load_average()}
    for name, pid in (("daemons", daemons_pid), ("station", station_pid)):
        cur = proc_sample(pid)
        before = prev.get(name)
        if cur is not None:
            cpu = None
            if before is not None and now > prev["t"]:
                cpu = 100.0 * (cur["cpu_s"] - before["cpu_s"]) / (now - prev["t"])
            s[name] = {**cur, "cpu_percent": None if cpu is None else round(cpu, 1)}
            prev[name] = cur
        else:
            s[name] = None
    prev["t"] = now
    st = _read_json(work / "station.json") or {}
    beats = hb.snapshot()
    s["station_status"] = {k: st.get(k) for k in ("readings_received", "readings_missed", "messages_missed",
                                                   "malformed", "recorder_alive", "not_alive", "skin_index",
                                                   "phase", "errors", "malloc", "camera_held",
                                                   "gc_full_collections")}
    s["published"] = (beats.get("reskin", {}).get("last") or {}).get("index")
    s["hb_missed"] = sum(d["missed"] for d in beats.values())
    s["hb_late"] = sum(d["late"] for d in beats.values())
    s["hb_not_running"] = sum(n for d in beats.values() for state, n in d["states"].items() if state != "running")
    s["daemon_drops"] = {n: (d.get("last") or {}).get("drops") for n, d in beats.items()}
    s["log_records"], s["log_bytes"] = tail.records, tail.bytes
    s["episodes"] = tail.count("episode")
    s["trials_started"] = tail.count("trial_start")
    s["trials_judged"] = tail.count("outcome")
    s["trials_cut"] = tail.count("trial_interrupted", "trial_aborted")
    return s


ROW_HEADER = ("  min | daemons MB  CPU% fds thr | station MB  CPU% fds thr | readings published received"
              " missed | hb miss late | episodes trials | records    MB | load")


def _row(s: dict, before: dict | None = None) -> str:
    """One sample; readings published (the skin daemon's index) and received since ``before``."""
    def proc(p):
        if not p:
            return "   (gone)              "
        cpu = "  -  " if p["cpu_percent"] is None else f"{p['cpu_percent']:5.1f}"
        return f"{p['rss_mb']:10.1f} {cpu} {p['fds']:3d} {p['threads']:3d}"

    def delta(key):
        now = s["published"] if key == "published" else s["station_status"].get(key)
        then = (before or {}).get("published") if key == "published" else \
            ((before or {}).get("station_status") or {}).get(key)
        return "-" if now is None or then is None else f"{now - then:,d}"
    st = s["station_status"]
    missed = (st.get("readings_missed") or 0) + (st.get("messages_missed") or 0)
    return (f"{s['t_s'] / 60:5.1f} |{proc(s['daemons'])} |{proc(s['station'])} | "
            f"{delta('published'):>18} {delta('readings_received'):>8} {missed:6d} | "
            f"{s['hb_missed']:7d} {s['hb_late']:4d} | "
            f"{s['episodes']:8d} {s['trials_judged']:6d} | {s['log_records']:7d} {s['log_bytes'] / 1e6:5.1f} | "
            f"{s['load1']:4.1f}")


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def _summary(logs: Path) -> dict:
    """``singulate analysis summary --logs LOGS --json``, the product's own reader, in a process of its own."""
    cmd = [str(Path(sys.executable).with_name("singulate")), "analysis", "summary", "--logs", str(logs), "--json"]
    if not Path(cmd[0]).exists():
        cmd = [sys.executable, "-c", "import sys; from station.cli import main; sys.exit(main())", *cmd[1:]]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=str(REPO))
    if out.returncode != 0:
        return {"error": (out.stderr or out.stdout).strip()[-500:]}
    data = json.loads(out.stdout)
    sessions = data.get("sessions", [])
    return {"sessions": len(sessions), "records": sum(s.get("records", 0) for s in sessions),
            "problems": sum(s.get("problems", 0) for s in sessions) + len(data.get("problems", []) or []),
            "episodes": (data.get("episodes") or {}).get("total"), "trials": data.get("trials")}


def slope_mb_per_h(samples: list[dict], proc: str, floor_s: float | None = None) -> float | None:
    """Least-squares slope of ``proc``'s RSS over the last 3/4 of the run, in MB per hour; with
    ``floor_s``, of the lowest RSS in each ``floor_s`` (a trend under the camera's backlog swings)."""
    pts = [(s["t_s"], s[proc]["rss_mb"]) for s in samples if s.get(proc)]
    if len(pts) < 3:
        return None
    start = pts[-1][0] / 4
    pts = [p for p in pts if p[0] >= start]
    if floor_s:
        bins: dict[int, list] = {}
        for t, rss in pts:
            bins.setdefault(int((t - start) // floor_s), []).append((t, rss))
        pts = [(sum(t for t, _ in b) / len(b), min(r for _, r in b)) for b in bins.values()]
    if len(pts) < 3:
        return None
    n = len(pts)
    mt, mr = sum(t for t, _ in pts) / n, sum(r for _, r in pts) / n
    var = sum((t - mt) ** 2 for t, _ in pts)
    if var == 0:
        return None
    return sum((t - mt) * (r - mr) for t, r in pts) / var * 3600.0


def verdict(r: dict) -> list[dict]:
    """Each check: what, the figure, passed (None: not judged on so short a run)."""
    samples, st, log, summ = r["samples"], r["station"] or {}, r["log"], r["summary"]
    checks = []

    def check(what, figure, ok):
        checks.append({"check": what, "figure": figure, "ok": ok})

    long_enough = bool(samples) and samples[-1]["t_s"] >= JUDGE_MEMORY_AFTER_S
    samples = [s for s in samples if s.get("station")]   # the last one, taken after the station left, says nothing
    for proc in ("daemons", "station"):
        slope = slope_mb_per_h(samples, proc)
        rss = [s[proc]["rss_mb"] for s in samples if s.get(proc)]
        floor = slope_mb_per_h(samples, proc, floor_s=300)
        fig = (f"{rss[0]:.1f} -> {max(rss):.1f} (max) -> {rss[-1]:.1f} MB; slope over the last 3/4 "
               + ("n/a" if slope is None else f"{slope:+.1f} MB/h")
               + ("" if floor is None else f" (of each 5 min's lowest: {floor:+.1f} MB/h)")) if rss else "no sample"
        check(f"{proc} memory flat (|slope| <= {FLAT_MB_PER_H:g} MB/h)", fig,
              (slope is not None and abs(slope) <= FLAT_MB_PER_H) if long_enough else None)
        fds = [s[proc]["fds"] for s in samples if s.get(proc)]
        if fds:
            q = fds[len(fds) // 4:]
            check(f"{proc} open fds flat (last 3/4)", f"{fds[0]} -> {min(q)}..{max(q)} -> {fds[-1]}",
                  (max(q) - min(q) <= 4) if long_enough else None)
    # a tactile station has no use for torch (~0.5 GB): it came along with skops once (docs/reliability.md)
    from analysis.vocabulary import IMAGE

    image = any(m in IMAGE for m in r.get("methods") or [])
    check("station never imported torch (tactile methods only)", f"torch imported: {st.get('torch_imported')}",
          None if image or "torch_imported" not in st else not st["torch_imported"])
    received, missed = st.get("readings_received") or 0, (st.get("readings_missed") or 0)
    check("station readings missed (recorder gaps + subscriber seq gaps) = 0",
          f"{received:,} received, {missed} readings + {st.get('messages_missed')} messages missed, "
          f"{st.get('malformed')} malformed", received > 0 and missed == 0 and st.get("messages_missed") == 0
          and st.get("malformed") == 0)
    beats = r["heartbeats"]
    check("heartbeats: none missed (seq gaps)", ", ".join(f"{n} {d['heard']} heard / {d['missed']} missed"
                                                        for n, d in sorted(beats.items())),
          bool(beats) and all(d["missed"] == 0 for d in beats.values()))
    check("heartbeats: none late (> 2 periods apart)",
          ", ".join(f"{n} {d['late']} (longest {d['max_gap_s']:.2f} s)" for n, d in sorted(beats.items())),
          all(d["late"] == 0 for d in beats.values()))
    # Not judged, shown: the heartbeat's index is read in the daemon's I/O thread while its device
    # thread publishes the readings, so on a busy machine the two drift apart by a stall's worth of
    # readings either way. Lost readings are the seq gaps above.
    skew = st.get("index_minus_received") or [None, None]
    check("readings received vs published (the skin heartbeat's index - received - missed, at 4 Hz)",
          f"{skew[0]}..{skew[1]}", None)
    not_alive = st.get("not_alive") or {}
    check("station saw every daemon alive throughout", f"{st.get('looks')} looks at 4 Hz, not alive: "
          + (", ".join(f"{n} {c}" for n, c in sorted(not_alive.items())) or "none"), not not_alive)
    states = {n: d["states"] for n, d in beats.items()}
    check("no daemon thread died (every heartbeat 'running'; daemons exit 0)",
          f"states {states}; exit {r.get('daemons_exit')}",
          all(set(s) == {"running"} for s in states.values()) and r.get("daemons_exit") == 0)
    check("station's recorder thread alive throughout; station exit 0",
          f"dead in {st.get('recorder_dead_looks')} looks; exit {r.get('station_exit')}; "
          f"errors {st.get('errors')}",
          st.get("recorder_dead_looks") == 0 and r.get("station_exit") == 0 and not st.get("errors"))
    by = log["by_type"]
    started, ended = by.get("trial_start", 0), by.get("outcome", 0) + by.get("trial_interrupted", 0) \
        + by.get("trial_aborted", 0)
    exps = st.get("experiments") or []
    check("every trial logged (each trial_start has its outcome)",
          f"{started} started, {by.get('outcome', 0)} judged, {by.get('trial_interrupted', 0)} interrupted, "
          f"{by.get('trial_aborted', 0)} aborted; {sum(e['finished'] for e in exps)} of {len(exps)} "
          f"experiments finished; {by.get('episode', 0)} episodes",
          started > 0 and started == ended and all(e["finished"] for e in exps))
    check("summary reads every record, Problems: 0",
          f"summary: {summ.get('records')} records in {summ.get('sessions')} sessions, "
          f"{summ.get('problems')} problems; the tail read {log['records']} ({log['unreadable']} unreadable)"
          + (f"; error {summ['error']}" if "error" in summ else ""),
          "error" not in summ and summ.get("problems") == 0 and summ.get("records") == log["records"]
          and log["unreadable"] == 0)
    return checks


def report(r: dict) -> str:
    lines = [f"soak of {r['minutes']:g} min, {r['started_utc']} -> {r['ended_utc']} UTC; {r['machine']}"]
    loads = [s["load1"] for s in r["samples"]]
    if loads:
        lines.append(f"load average (1 min) over the run: median {sorted(loads)[len(loads) // 2]:.1f}, "
                     f"{min(loads):.1f}..{max(loads):.1f}")
    lines.append(ROW_HEADER)
    lines += [_row(s, r["samples"][i - 1] if i else None) for i, s in enumerate(r["samples"])]
    for name in ("daemons", "station"):
        cpu = sorted(s[name]["cpu_percent"] for s in r["samples"] if s.get(name) and s[name]["cpu_percent"] is not None)
        if cpu:
            lines.append(f"{name} CPU: median {cpu[len(cpu) // 2]:.1f} % of a core ({cpu[0]:.1f}..{cpu[-1]:.1f})")
    late = r["samples"][len(r["samples"]) // 4:]    # the last 3/4, as the memory slopes
    for name in ("daemons", "station"):
        heap = [s[name]["heap_mb"] for s in late if s.get(name) and "heap_mb" in s[name]]
        anon = [s[name]["anon_mb"] for s in late if s.get(name) and "anon_mb" in s[name]]
        if heap:
            lines.append(f"{name} native memory over the last 3/4: [heap] {min(heap):.1f}..{max(heap):.1f} MB, "
                         f"anonymous {min(anon):.1f}..{max(anon):.1f} MB")
    malloc = [m for m in ((s.get("station_status") or {}).get("malloc") for s in late) if m]
    if malloc:
        lines.append("station malloc (mallinfo2) over the last 3/4: "
                     + ", ".join(f"{k} {min(m[k] for m in malloc):.1f}..{max(m[k] for m in malloc):.1f}"
                                 for k in ("arena", "free", "in_use", "mmap")) + " MB")
    status = [s.get("station_status") or {} for s in r["samples"]]
    in_use = [(s["t_s"], st["malloc"]["in_use"]) for s, st in zip(r["samples"], status) if st.get("malloc")]
    if in_use and in_use[-1][0] - in_use[0][0] >= 1200:
        first = min(m for t, m in in_use if t < in_use[0][0] + 600)
        last = min(m for t, m in in_use if t > in_use[-1][0] - 600)
        lines.append(f"station malloc in use, lowest of the first 10 sampled minutes {first:.1f} MB, "
                     f"of the last 10 {last:.1f} MB")
    held = [st["camera_held"] for st in status if st.get("camera_held")]
    if held:
        lines.append("station camera buffer: " + ", ".join(
            f"{k} {min(h[k] for h in held):g}..{max(h[k] for h in held):g}" for k in ("frames", "mb")))
    full = [st["gc_full_collections"] for st in status if "gc_full_collections" in st]
    if full:
        lines.append(f"station full garbage collections: {full[-1] - full[0]} in the run")
    drops = (r["samples"][-1]["daemon_drops"] if r["samples"] else {})
    lines.append("daemon-side drops (heartbeat 'drops', the daemon's own count): "
                 + ", ".join(f"{n} {d}" for n, d in sorted(drops.items())))
    lines.append("")
    for c in r["checks"]:
        mark = {True: "PASS", False: "FAIL", None: " -- "}[c["ok"]]
        lines.append(f"[{mark}] {c['check']}: {c['figure']}")
    if r.get("heartbeats_late_at"):
        lines.append("late heartbeats (UTC, daemon, interval s): "
                     + ", ".join(f"{t[11:]} {n} {g}" for t, n, g in r["heartbeats_late_at"][:30]))
    if (r["station"] or {}).get("not_alive_at"):
        lines.append("station saw not alive (UTC, daemon, liveness, age s): "
                     + ", ".join(f"{t[11:]} {n} {l} {a}" for t, n, l, a in r["station"]["not_alive_at"][:30]))
    bad = [c for c in r["checks"] if c["ok"] is False]
    lines.append("verdict: " + ("PASS" if not bad else f"FAIL ({len(bad)} check(s))"))
    return "\n".join(lines)


def _utc() -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())


def _cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return f'"{line.split(":", 1)[1].strip()}"'
    except OSError:
        pass
    return platform.processor()


def main(argv=None) -> int:
    from station.policies import TACTILE_METHODS

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=60.0, help="how long the station runs experiments (default 60)")
    p.add_argument("--sample-s", type=float, default=60.0, help="seconds between samples (default 60)")
    p.add_argument("--trials", type=int, default=5, help="trials per method in each experiment (default 5)")
    p.add_argument("--methods", nargs="+", default=list(TACTILE_METHODS),
                   help="methods of each experiment (default: " + " ".join(TACTILE_METHODS) + ")")
    p.add_argument("--seed", type=int, default=0, help="schedule seed of the first experiment (default 0)")
    p.add_argument("--model", type=Path, default=None,
                   help="classifier file (default: the first experiment collects the bootstrap episodes)")
    p.add_argument("--config", default=None, help="config file the daemons' config starts from")
    p.add_argument("--base-port", type=int, default=None, help="first port (default: a free one)")
    p.add_argument("--out", default=None, help="work folder: config, logs, models, samples (default: a temp folder)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--quiet", action="store_true", help="no row per sample while it runs")
    p.add_argument("--report", type=Path, metavar="SOAK_JSON",
                   help="print the table and verdict of a finished run (its soak.json) again")
    # the station process (started by the supervisor)
    p.add_argument("--station", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--status", help=argparse.SUPPRESS)
    p.add_argument("--logs", help=argparse.SUPPRESS)
    p.add_argument("--models", help=argparse.SUPPRESS)
    p.add_argument("--until-s", type=float, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.station:
        return station_main(args)
    if args.report:
        result = json.loads(args.report.read_text())
        result["checks"] = verdict(result)
        print(report(result))
        return 0 if all(c["ok"] is not False for c in result["checks"]) else 1
    result = supervise(args)
    Path(result["work"], "soak.json").write_text(json.dumps(result, indent=1, default=str))
    print(json.dumps(result, indent=1, default=str) if args.json else report(result))
    return 0 if all(c["ok"] is not False for c in result["checks"]) else 1


if __name__ == "__main__":
    sys.exit(main())
