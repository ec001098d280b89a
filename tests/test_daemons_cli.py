"""`singulate daemons --sim` as a process, looked at with status / tap / call like a user would."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from hw_daemons.config import load_config
from hw_daemons.streams import Subscriber
from tests.helpers import REPO, SimDaemons, free_base_port, write_sim_config


def singulate(*args, timeout=30):
    return subprocess.run([sys.executable, "-m", "station.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def daemons(tmp_path_factory):
    cfg = write_sim_config(tmp_path_factory.mktemp("cfg") / "sim.toml", free_base_port())
    d = SimDaemons(cfg)
    try:
        d.wait_ready()
        yield d
    finally:
        d.stop()


def test_status_shows_every_daemon_alive(daemons):
    r = singulate("status", "--config", str(daemons.config), "--json")
    assert r.returncode == 0, r.stderr
    rows = {row["daemon"]: row for row in json.loads(r.stdout)}
    assert set(rows) == {"reskin", "franka", "delta", "camera", "world"}
    assert all(row["liveness"] == "alive" for row in rows.values())
    text = singulate("status", "--config", str(daemons.config))
    assert text.returncode == 0 and "reskin" in text.stdout and "alive" in text.stdout


def test_reskin_stream_carries_readings_with_timestamps(daemons):
    cfg = load_config(daemons.config, sim=True)
    with Subscriber(cfg.endpoint("reskin", "pub"), ["reskin"]) as sub:
        msgs = [sub.recv(timeout=5) for _ in range(20)]
    assert all(m is not None for m in msgs)
    b = np.concatenate([m.arrays["b"] for m in msgs])
    t = np.concatenate([m.arrays["t_mono"] for m in msgs])
    assert b.shape[1] == 15 and b.dtype == np.float32
    assert np.all(np.diff(t) > 0)
    assert np.abs(b).max() > 100  # real-looking baselines of hundreds of µT


def test_camera_stream_carries_rgb_frames_at_an_eighth_of_the_skin_rate(daemons):
    cfg = load_config(daemons.config, sim=True)
    with Subscriber(cfg.endpoint("camera", "pub"), ["camera", "hb.camera"]) as sub:
        frames, t, beats = [], [], []
        while len(t) < 25 or not beats:
            m = sub.recv(timeout=5)
            assert m is not None, "no camera message for 5 s"
            if m.topic == "hb.camera":
                beats.append(m.fields)
                continue
            assert m.fields["n"] == len(m.arrays["frame"]) == len(m.arrays["t_mono"])
            frames.append(m.arrays["frame"])
            t.extend(m.arrays["t_mono"])
    f = np.concatenate(frames)
    assert f.dtype == np.uint8 and f.shape[1:] == (480, 640, 3)
    assert np.all(np.diff(t) > 0)
    # 50 frames per simulated second (speed 1 here): 400 Hz of ReSkin / 8
    assert np.median(np.diff(t)) == pytest.approx(1 / 50, rel=0.01)
    assert f.std() > 10  # a picture, not a blank frame
    assert beats[-1]["daemon"] == "camera" and beats[-1]["backend"] == "sim"


def test_tap_camera_describes_frames(daemons):
    r = singulate("tap", "camera", "--config", str(daemons.config), "--count", "2", "--timeout", "10")
    assert r.returncode == 0, r.stderr
    assert "frame[1, 480, 640, 3]" in r.stdout


def test_tap_json_prints_one_object_per_line(daemons):
    r = singulate("tap", "reskin", "--config", str(daemons.config), "--json", "--count", "3", "--timeout", "10")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 3
    obj = json.loads(lines[0])
    assert obj["topic"] == "reskin" and len(obj["b"][0]) == 15


def test_tap_rate_reports_the_stream_rate(daemons):
    r = singulate("tap", "reskin", "--config", str(daemons.config), "--rate", "--count", "2")
    assert r.returncode == 0, r.stderr
    assert "readings/s" in r.stdout and "gaps" in r.stdout


def test_call_prints_the_reply_and_fails_clearly(daemons):
    ok = singulate("call", "reskin", "status", "--config", str(daemons.config))
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["daemon"] == "reskin"
    bad = singulate("call", "franka", "move", "dz=down", "--config", str(daemons.config))
    assert bad.returncode != 0 and "dz" in bad.stderr
    unknown = singulate("call", "delta", "fly", "--config", str(daemons.config))
    assert unknown.returncode != 0 and "fly" in unknown.stderr


def test_a_taken_endpoint_is_a_one_line_failure(daemons):
    r = singulate("daemons", "--sim", "--config", str(daemons.config), timeout=60)
    assert r.returncode != 0
    assert "cannot bind" in r.stderr.strip().splitlines()[-1]


def test_sigint_shuts_down_cleanly(tmp_path):
    d = SimDaemons(write_sim_config(tmp_path / "c.toml", free_base_port()))
    d.wait_ready()
    code, err = d.stop()
    assert code == 0, err
    assert "all daemons stopped" in err


# ---- issue 11's command line, tried as a new user would

def piped_into_head(*args, lines=1, timeout=30):
    """``singulate ARGS | head -LINES``: the reader closes the pipe early."""
    p = subprocess.Popen([sys.executable, "-m", "station.cli", *args], cwd=REPO,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    head = subprocess.run(["head", f"-{lines}"], stdin=p.stdout, capture_output=True, timeout=timeout)
    p.stdout.close()
    err = p.stderr.read().decode()
    return p.wait(timeout), head.stdout.decode(), err


@pytest.mark.parametrize("args, lines", [
    (("tap", "reskin"), 1),
    (("call", "franka", "status"), 40),
    (("call", "franka", "help"), 3),
    (("status",), 1),
])
def test_a_closed_pipe_ends_a_verb_quietly(daemons, args, lines):
    code, out, err = piped_into_head(*args, "--config", str(daemons.config), lines=lines)
    assert out.strip(), "head got nothing"
    assert "Traceback" not in err and "BrokenPipe" not in err, err
    assert code == 0


def test_tap_text_prints_values_not_only_shapes(daemons):
    r = singulate("tap", "reskin", "--config", str(daemons.config), "--count", "1", "--timeout", "10")
    assert r.returncode == 0, r.stderr
    line = r.stdout.strip()
    b_text = line.split("b[", 1)[1].split("temp[", 1)[0]          # "1, 15] [-535.40 933.20 ...]"
    values = [float(v) for v in b_text.split("[", 1)[1].split("]", 1)[0].split()]
    assert len(values) == 15 and max(abs(v) for v in values) > 100   # the skin's baselines, in µT


def test_tap_offers_only_the_streams_of_configured_daemons(tmp_path):
    cfg = write_sim_config(tmp_path / "c.toml", free_base_port(), extra="[daemons.camera]\nenabled = false\n")
    r = singulate("tap", "camera", "--config", str(cfg), "--timeout", "1")
    assert r.returncode == 2
    assert "camera" not in r.stderr.split("streams:", 1)[1], r.stderr
    r = singulate("tap", "--help")
    assert r.returncode == 0


def test_call_to_a_port_where_nothing_listens_gives_a_hint_quickly(tmp_path):
    cfg = write_sim_config(tmp_path / "c.toml", free_base_port())
    t0 = time.monotonic()
    r = singulate("call", "franka", "status", "--config", str(cfg))
    assert time.monotonic() - t0 < 8
    assert r.returncode != 0
    last = r.stderr.strip().splitlines()[-1]
    assert "nothing" in last and "singulate status" in last and "--base-port" in last, last


@pytest.mark.parametrize("spelling", ["nan", "NaN", "inf", "-Infinity"])
def test_call_non_finite_numbers_give_the_same_clear_message(daemons, spelling):
    r = singulate("call", "franka", "move", f"dz={spelling}", "--config", str(daemons.config))
    assert r.returncode != 0
    assert "must be finite" in r.stderr, r.stderr
