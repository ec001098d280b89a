"""Faults and bad inputs thrown at the device code and the config loader, counted.

Run:  .venv/bin/python bench/fault_devices.py [--n 2000] [--seed 0]

For docs/reliability.md ("Devices" and "Configuration"): per input class, how
many were tried, what happened (a value, a counted / one-line error, or an
uncaught exception) and what good data was lost. Random inputs from a seeded
generator, so a run can be repeated; the real ReSkin recordings in ../shared/data.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from hw_daemons.config import DAEMON_SECTIONS, SECTIONS, ConfigError, load_config  # noqa: E402
from hw_daemons.delta.protocol import AckParser, DeltaProtocolError, encode_command  # noqa: E402
from hw_daemons.franka.backend import LimitViolation, SafetyLimits  # noqa: E402
from hw_daemons.reskin.framing import (FRAME_BYTES, AsciiFrameDecoder, FrameDecoder, encode_ascii,  # noqa: E402
                                       encode_binary, frame_health)

DATA = REPO.parent / "shared" / "data" / "reskin_indentation_real.npz"


def _chunked(rng, data: bytes):
    i = 0
    while i < len(data):
        k = int(rng.integers(1, 4097))
        yield data[i:i + k]
        i += k


def reskin_binary(rng, n: int, frames: np.ndarray) -> dict:
    """Streams of real frame runs, cut frames, junk and CR LF runs; the inner frames of every
    run of >= 3 intact frames must come out. Each stream ends with 12 good frames: a decoder
    holds back bytes it cannot judge yet, which a live stream's next bytes decide."""
    c = Counter({"uncaught exception (must be 0)": 0, "bytes unaccounted for (must be 0)": 0})
    for _ in range(n):
        parts, expect = [], []
        for _ in range(int(rng.integers(1, 12))):
            kind = rng.integers(0, 4)
            if kind == 0:
                i, k = int(rng.integers(0, len(frames) - 10)), int(rng.integers(1, 10))
                parts.append(encode_binary(frames[i:i + k]))
                if k >= 3:
                    expect.append(frames[i + 1:i + k - 1])     # the edges may be lost to a neighbour's junk
            elif kind == 1:
                b = encode_binary(frames[int(rng.integers(0, len(frames) - 1))][None])
                parts.append(b[:int(rng.integers(1, FRAME_BYTES))])
            elif kind == 2:
                parts.append(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
            else:
                parts.append(b"\r\n" * int(rng.integers(1, 200)))
        data = b"".join(parts) + encode_binary(frames[:12])   # so that nothing waits for more bytes
        dec = FrameDecoder()
        try:
            got = [dec.feed(x).readings for x in _chunked(rng, data)]
        except Exception:
            c["uncaught exception (must be 0)"] += 1
            continue
        got = np.concatenate(got) if got else np.empty((0, 20), np.float32)
        c["streams"] += 1
        c["bytes"] += len(data)
        c["frames out"] += len(got)
        c["invalid frames out (must be 0)"] += int(frame_health(got)["bad"].sum())
        t = dec.totals
        if (t["frames"] + t["invalid_frames"]) * FRAME_BYTES + t["dropped_bytes"] + dec.pending_bytes != len(data):
            c["bytes unaccounted for (must be 0)"] += 1
        out = {r.tobytes() for r in got}
        for run in expect:
            c["frames inside intact runs"] += len(run)
            c["of them lost (must be 0)"] += sum(r.tobytes() not in out for r in run)
    return dict(c)


def reskin_ascii(rng, n: int, frames: np.ndarray) -> dict:
    c = Counter({"uncaught exception (must be 0)": 0})
    for _ in range(n):
        parts, expect = [], []
        for _ in range(int(rng.integers(1, 12))):
            kind = rng.integers(0, 4)
            if kind == 0:
                i, k = int(rng.integers(0, len(frames) - 10)), int(rng.integers(1, 10))
                parts.append(b"\r\n" + encode_ascii(frames[i:i + k]))     # starts a line: all k are whole
                expect.append(k)
            elif kind == 1:
                parts.append(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
            elif kind == 2:
                parts.append(b"e\t" * int(rng.integers(1, 30)))
            else:
                parts.append(b"\r\n" * int(rng.integers(1, 50)))
        data = b"".join(parts)
        dec = AsciiFrameDecoder(skip_first_line=False)
        try:
            got = sum(len(dec.feed(x).readings) for x in _chunked(rng, data))
        except Exception:
            c["uncaught exception (must be 0)"] += 1
            continue
        c["streams"] += 1
        c["whole lines of real frames sent"] += sum(expect)
        c["frames out"] += got
        c["lost (must be 0)"] += max(0, sum(expect) - got)
        c["made up (must be 0)"] += max(0, got - sum(expect))
    return dict(c)


def gripper_replies(rng, n: int) -> dict:
    words = [b"~\r\n", b"~\n", b"~", b"\r\n", b"\n", b"~oops\r\n", b"MC dbg\r\n", b"~ \r\n", b"~~\r\n", b"x" * 300]
    c = Counter({"uncaught exception (must be 0)": 0, "miscounted (must be 0)": 0})
    for _ in range(n):
        data = b"".join(words[int(i)] if i < len(words) else rng.integers(0, 256, 20, dtype=np.uint8).tobytes()
                        for i in rng.integers(0, len(words) + 3, int(rng.integers(1, 40))))
        want = sum(ln.removesuffix(b"\r") == b"~" for ln in data.split(b"\n")[:-1])
        p = AckParser()
        try:
            got = sum(p.feed(x) for x in _chunked(rng, data))
        except Exception:
            c["uncaught exception (must be 0)"] += 1
            continue
        c["streams"] += 1
        c["ack lines"] += want
        c["miscounted (must be 0)"] += got != want
    for _ in range(n):
        strokes = rng.choice([0.01, 0.05, math.nan, math.inf, -math.inf, -1.0, 1e300], 6)
        try:
            encode_command(list(strokes))
            c["strokes encoded"] += 1
            c["non-finite encoded (must be 0)"] += not np.isfinite(strokes).all()
        except DeltaProtocolError:
            c["strokes refused (NaN/inf)"] += 1
    return dict(c)


def gripper_firmware(moves: int) -> dict:
    """The driver against the fake firmware's bad modes: no move may be confirmed by another's ack."""
    sys.path.insert(0, str(REPO))
    from hw_daemons.delta.driver import DeltaSerial, GripperError
    from hw_daemons.delta.kinematics import close_fingertips, inverse
    from tests.mocks.fake_delta import FakeDeltaFirmware

    strokes = inverse(close_fingertips())
    c = Counter({"any mode: confirmed by another move's ack (must be 0)": 0})
    for mode in ("late_once", "fake_ack", "silent", "garbage", "reset", "noisy_ok", "always_late"):
        # acks 0.3 s after the timeout, well inside the window a late ack is waited for
        with FakeDeltaFirmware(mode="ok" if mode == "always_late" else mode, late_ack_s=0.6,
                               move_time_s=0.6 if mode == "always_late" else 0.01) as fake:
            d = DeltaSerial(fake.port, ack_timeout_s=0.3, reset_wait_s=0.01)
            d.connect()
            for i in range(moves):
                if mode in ("late_once", "reset") and i % 2 == 0:
                    fake.mode = mode
                n_acks = len(fake.acked_at)
                try:
                    d.send_strokes(strokes)
                    done = time.monotonic()
                    c[f"{mode}: confirmed"] += 1
                    # confirmed only by an ack the firmware wrote for this move, after it was received
                    own = [t for t in fake.acked_at[n_acks:] if t <= done]
                    if not own or (fake.received_at and fake.received_at[-1] > own[-1]):
                        c["any mode: confirmed by another move's ack (must be 0)"] += 1
                except GripperError:
                    c[f"{mode}: device_error"] += 1
            d.disconnect()
    return dict(c)


def arm_limits(rng, n: int) -> dict:
    from hw_daemons.franka.safe_arm import SafeArm
    from hw_daemons.franka.sim import SimArm
    from hw_daemons.world import ManualClock

    c = Counter({"accepted but degenerate (must be 0)": 0, "uncaught exception (must be 0)": 0,
                 "pose outside the box after a move (must be 0)": 0})
    odd = [math.nan, math.inf, -math.inf, 0.0, -0.3, 1e300, -1e300]
    for _ in range(n):
        kw = {k: float(rng.choice(odd)) if rng.random() < 0.2 else v
              for k, v in SafetyLimits().__dict__.items()}
        try:
            lim = SafetyLimits(**kw)
        except ValueError:
            c["limit sets refused at start"] += 1
            continue
        c["limit sets accepted"] += 1
        ok = all(math.isfinite(getattr(lim, k)) for k in kw) and lim.z_min < lim.z_max
        c["accepted but degenerate (must be 0)"] += not ok
    lim = SafetyLimits()
    clock = ManualClock()
    arm = SafeArm(SimArm(clock=clock, rate_hz=50), lim, clock=clock)
    arm.backend.connect()
    for _ in range(n):
        delta = rng.normal(0, 0.08, 3)
        if rng.random() < 0.1:
            delta[int(rng.integers(0, 3))] = rng.choice(odd)
        speed = float(rng.choice([0.1, 0.2, 0.02, 0.5, 1e-300, 0.0, math.nan]))
        if rng.random() < 0.05:
            arm.backend._pose = [math.nan, 0.0, 0.26]      # a pose reading gone bad
        try:
            arm.move_relative(*map(float, delta), speed=speed)
            c["moves made"] += 1
        except LimitViolation:
            c["moves refused"] += 1
        except Exception:
            c["uncaught exception (must be 0)"] += 1
        p = arm.backend.pose()
        if all(map(math.isfinite, p)):
            try:
                lim.check_pose(p)
            except LimitViolation:
                c["pose outside the box after a move (must be 0)"] += 1
        else:
            arm.backend._pose = list(arm.backend.start)
    return dict(c)


def _random_value(rng):
    kind = rng.integers(0, 9)
    return [lambda: int(rng.integers(-2**40, 2**40)), lambda: int(rng.integers(-5, 70000)),
            lambda: float(rng.choice([math.nan, math.inf, -math.inf, 0.0, -1.0, 1e300])),
            lambda: float(rng.normal(0, 1)), lambda: bool(rng.integers(0, 2)),
            lambda: rng.choice(["", "sim", "serial", "silk", "loud", "tcp://127.0.0.1:70000", "no/dir/x.log",
                                "\u00b5\n\"'"]),
            lambda: [float(x) for x in rng.normal(0.3, 0.2, int(rng.integers(0, 8)))],
            lambda: {"a": 1}, lambda: ["x", 1, True]][kind]()


def config_values(rng, n: int) -> dict:
    import dataclasses

    import tomli_w

    keys = [(s, f.name) for s, cls in SECTIONS.items() for f in dataclasses.fields(cls)]
    keys += [("daemons", d, f.name) for d, cls in DAEMON_SECTIONS.items() for f in dataclasses.fields(cls)]
    keys += [("sim", "sped"), ("heights", "increment"), ("daemons", "camra", "x")]
    c = Counter({"uncaught exception (must be 0)": 0, "error not naming the file, or not one line (must be 0)": 0,
                 "random bytes: uncaught exception (must be 0)": 0})
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "lab.toml"
        for _ in range(n):
            over: dict = {}
            for _ in range(int(rng.integers(1, 4))):
                k = keys[int(rng.integers(0, len(keys)))]
                node = over
                for part in k[:-1]:
                    node = node.setdefault(part, {}) if isinstance(node.get(part, {}), dict) else {}
                node[k[-1]] = _random_value(rng)
            path.write_text(tomli_w.dumps(over))
            try:
                load_config(path)
                c["loaded"] += 1
            except ConfigError as exc:
                msg = str(exc)
                c["one-line ConfigError"] += 1
                c["error not naming the file, or not one line (must be 0)"] += ("lab.toml" not in msg
                                                                                 or "\n" in msg)
            except Exception:
                c["uncaught exception (must be 0)"] += 1
                traceback.print_exc()
        for _ in range(n // 4):
            path.write_bytes(rng.integers(0, 256, int(rng.integers(0, 200)), dtype=np.uint8).tobytes())
            try:
                load_config(path)
                c["random bytes: loaded"] += 1
            except ConfigError:
                c["random bytes: one-line ConfigError"] += 1
            except Exception:
                c["random bytes: uncaught exception (must be 0)"] += 1
    return dict(c)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="random inputs per class")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--firmware-moves", type=int, default=10, help="moves per fake firmware mode (real time)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    frames = np.load(DATA)["reskin"]
    bad = 0
    for name, run in (("ReSkin binary decoder", lambda: reskin_binary(rng, args.n, frames)),
                      ("ReSkin ASCII decoder", lambda: reskin_ascii(rng, args.n, frames)),
                      ("gripper replies and strokes", lambda: gripper_replies(rng, args.n)),
                      ("gripper driver vs fake firmware", lambda: gripper_firmware(args.firmware_moves)),
                      ("arm limits and SafeArm", lambda: arm_limits(rng, args.n)),
                      ("config values", lambda: config_values(rng, args.n))):
        t0 = time.perf_counter()
        result = run()
        print(f"{name} ({time.perf_counter() - t0:.1f} s):")
        for k, v in result.items():
            print(f"  {k:<58} {v:>10,}")
            bad += v if "must be 0" in k else 0
    print("problems:", bad)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
