"""Authenticated, encrypted links between machines (CurveZMQ): no key or a wrong key moves nothing.

Issue 9, "What broke" 3: with ``network.host = "0.0.0.0"`` anyone on the
network moved the arm. Now binding beyond loopback needs keys; a client
without a key on the allow-list gets no stream and no command. The last
tests run the daemons and the clients in separate processes in two network
namespaces joined by a veth pair (a real non-loopback TCP link), as root.
"""

import json
import os
import shutil
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from hw_daemons import auth
from hw_daemons.commands import CommandClient, DaemonUnavailable
from hw_daemons.config import load_config
from hw_daemons.daemon import Daemon, command
from hw_daemons.streams import Subscriber
from tests.helpers import REPO, free_base_port, free_port, write_sim_config


def ep():
    return f"tcp://127.0.0.1:{free_port()}"


class Arm(Daemon):
    topic = "arm"
    moves = 0

    @command
    def cmd_move(self, dz: float = 0.0) -> dict:
        self.moves += 1
        return {"moves": self.moves}

    def poll(self):
        self.publish(fields={"z": 0.26})
        self._stop.wait(0.02)
        return True


def keys_config(tmp_path: Path, keys: Path, client: str = "client", host: str = "127.0.0.1",
                base: int | None = None, server: bool = True, client_side: bool = True) -> Path:
    lines = ["[network]", f'host = "{host}"', f"base_port = {base or free_base_port()}"]
    if server:
        lines += [f'server_secret_key = "{keys}/server.key_secret"', f'allowed_clients = "{keys}/allowed_clients"']
    if client_side:
        lines += [f'client_secret_key = "{keys}/{client}.key_secret"', f'server_public_key = "{keys}/server.key"']
    path = tmp_path / f"{client}-{host}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def keys(tmp_path):
    folder = tmp_path / "keys"
    auth.make_keys(folder, "client")
    # a key pair that is NOT on the allow-list: made elsewhere, never copied into allowed_clients
    import zmq.auth
    zmq.auth.create_certificates(folder, "stranger")
    return folder


def test_singulate_keys_makes_pairs_and_the_allow_list_and_never_overwrites(tmp_path):
    r = subprocess.run([sys.executable, "-m", "station.cli", "keys", str(tmp_path / "k")], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    k = tmp_path / "k"
    for f in ("server.key", "server.key_secret", "client.key", "client.key_secret", "allowed_clients/client.key"):
        assert (k / f).is_file(), f
    assert (k / "server.key_secret").stat().st_mode & 0o077 == 0
    assert "server_secret_key" in r.stdout and "client_secret_key" in r.stdout
    again = subprocess.run([sys.executable, "-m", "station.cli", "keys", str(k)], cwd=REPO,
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "not overwritten" in again.stderr
    second = subprocess.run([sys.executable, "-m", "station.cli", "keys", str(k), "--client", "laptop2"],
                            cwd=REPO, capture_output=True, text=True, timeout=60)
    assert second.returncode == 0 and (k / "allowed_clients" / "laptop2.key").is_file()


def test_daemons_refuse_to_bind_beyond_loopback_without_keys(tmp_path):
    cfg = tmp_path / "open.toml"
    cfg.write_text(f'[network]\nhost = "0.0.0.0"\nbase_port = {free_base_port()}\n')
    r = subprocess.run([sys.executable, "-m", "station.cli", "daemons", "--sim", "--config", str(cfg)],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    last = r.stderr.strip().splitlines()[-1]
    assert "not loopback" in last and "singulate keys" in last, last


def test_unreadable_keys_are_one_line_errors(tmp_path, keys):
    cfg = load_config(keys_config(tmp_path, keys))
    assert auth.server_keys(cfg) is not None and auth.client_keys(cfg) is not None
    bad = tmp_path / "bad.toml"
    bad.write_text(f'[network]\nserver_secret_key = "{keys}/server.key"\nallowed_clients = "{keys}/allowed_clients"\n')
    with pytest.raises(auth.AuthError, match="no secret key"):
        auth.server_keys(load_config(bad))
    bad.write_text(f'[network]\nserver_secret_key = "{keys}/server.key_secret"\nallowed_clients = "{tmp_path}"\n')
    with pytest.raises(auth.AuthError, match="allowed_clients"):
        auth.server_keys(load_config(bad))
    bad.write_text(f'[network]\nclient_secret_key = "{keys}/client.key_secret"\n')
    with pytest.raises(auth.AuthError, match="together"):
        auth.client_keys(load_config(bad))


def test_a_client_beyond_loopback_without_keys_is_refused_before_it_sends():
    with pytest.raises(auth.AuthError, match="singulate keys"):
        CommandClient("tcp://10.1.2.3:5553")
    with pytest.raises(auth.AuthError):
        Subscriber("tcp://10.1.2.3:5552", ["arm"])


def test_only_an_allowed_key_gets_commands_and_streams(tmp_path, keys):
    cfg = load_config(keys_config(tmp_path, keys))
    d = Arm("arm", ep(), ep(), heartbeat_period=0.1)
    d.keys = auth.server_keys(cfg)
    d.start()
    try:
        good = auth.client_keys(cfg)
        stranger_cfg = load_config(keys_config(tmp_path, keys, client="stranger"))
        stranger = auth.client_keys(stranger_cfg)
        with CommandClient(d.cmd_endpoint, timeout=2, retries=1, keys=good) as c:
            assert c.call("move", dz=-0.01) == {"moves": 1}
        for k in (None, stranger):
            with CommandClient(d.cmd_endpoint, timeout=0.5, retries=1, keys=k) as c:
                with pytest.raises(DaemonUnavailable):
                    c.call("move", dz=-0.01)
        assert d.moves == 1
        with Subscriber(d.pub_endpoint, ["arm"], keys=good) as sub:
            assert sub.recv(timeout=3) is not None
        for k in (None, stranger):
            with Subscriber(d.pub_endpoint, ["arm"], keys=k) as sub:
                assert sub.recv(timeout=1.0) is None
    finally:
        d.stop()


def test_a_refused_client_gets_daemon_unavailable_not_a_send_that_blocks_forever(tmp_path, keys):
    """CI hung here once (pytest-timeout, 300 s, in ``sock.send``): when the server refuses the
    handshake before the request is sent, libzmq drops the connection's pipe and a REQ socket's
    send blocks until a peer appears, which never happens. Now the send has the call's timeout."""
    import threading

    cfg = load_config(keys_config(tmp_path, keys))
    d = Arm("arm", ep(), ep(), heartbeat_period=0.1)
    d.keys = auth.server_keys(cfg)
    d.start()
    try:
        stranger = auth.client_keys(load_config(keys_config(tmp_path, keys, client="stranger")))
        for k in (None, stranger):
            c = CommandClient(d.cmd_endpoint, timeout=0.5, retries=2, keys=k)
            c._socket()                      # connected, and the handshake refused before the call
            time.sleep(0.5)
            said = []

            def call():
                try:
                    c.call("move", dz=-0.01)
                except DaemonUnavailable as exc:
                    said.append(str(exc))
            t = threading.Thread(target=call, daemon=True)
            t.start()
            t.join(10)
            assert not t.is_alive(), "the call blocked in send"
            assert said and "no reply to 'move'" in said[0]
            c.close()
        assert d.moves == 0
    finally:
        d.stop()


# ---------------------------------------------------------------- two machines: network namespaces

def _can_make_namespaces() -> str | None:
    if os.geteuid() != 0:
        return "needs root to create network namespaces"
    if shutil.which("ip") is None:
        return "needs iproute2's ip command (apt-get install iproute2)"
    probe = f"sgl-probe-{uuid.uuid4().hex[:6]}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"cannot create a network namespace here: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "delete", probe], capture_output=True)
    return None


@pytest.fixture
def two_machines():
    """A robot PC and an operator laptop: two namespaces, a veth pair, 10.77.X.1 and 10.77.X.2."""
    why = _can_make_namespaces()
    if why:
        pytest.skip(why)
    tag = uuid.uuid4().hex[:6]
    robot, laptop = f"sgl-robot-{tag}", f"sgl-laptop-{tag}"
    subnet = 10 + int(tag[:2], 16) % 200
    robot_ip, laptop_ip = f"10.77.{subnet}.1", f"10.77.{subnet}.2"
    steps = [["ip", "netns", "add", robot], ["ip", "netns", "add", laptop],
             ["ip", "link", "add", f"vr{tag}", "type", "veth", "peer", "name", f"vl{tag}"],
             ["ip", "link", "set", f"vr{tag}", "netns", robot], ["ip", "link", "set", f"vl{tag}", "netns", laptop],
             ["ip", "-n", robot, "addr", "add", f"{robot_ip}/24", "dev", f"vr{tag}"],
             ["ip", "-n", laptop, "addr", "add", f"{laptop_ip}/24", "dev", f"vl{tag}"],
             ["ip", "-n", robot, "link", "set", f"vr{tag}", "up"], ["ip", "-n", laptop, "link", "set", f"vl{tag}", "up"],
             ["ip", "-n", robot, "link", "set", "lo", "up"], ["ip", "-n", laptop, "link", "set", "lo", "up"]]
    try:
        for step in steps:
            subprocess.run(step, check=True, capture_output=True, text=True)
        yield {"robot": robot, "laptop": laptop, "robot_ip": robot_ip}
    finally:  # also when the test failed: nothing left behind
        for ns in (robot, laptop):
            subprocess.run(["ip", "netns", "pids", ns], capture_output=True)
            subprocess.run(["ip", "netns", "delete", ns], capture_output=True)


RAW_MOVE = """
import sys, zmq, msgpack
s = zmq.Context().socket(zmq.REQ)
s.setsockopt(zmq.LINGER, 0)
s.connect(sys.argv[1])
s.send(msgpack.packb({"v": 1, "id": "x", "cmd": "move", "args": {"dz": -0.02}}))
print("reply" if s.poll(3000) else "no reply")
"""


def in_ns(ns: str, *args, timeout=30, **kw):
    return subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-m", "station.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout, **kw)


def test_two_machines_over_tcp_a_wrong_key_cannot_move_the_arm(tmp_path, keys, two_machines):
    base = free_base_port()
    robot_cfg = keys_config(tmp_path, keys, host="0.0.0.0", base=base)
    laptop = keys_config(tmp_path, keys, host=two_machines["robot_ip"], base=base, server=False)
    stranger = keys_config(tmp_path, keys, client="stranger", host=two_machines["robot_ip"], base=base,
                           server=False)
    no_key = tmp_path / "nokey.toml"
    no_key.write_text(f'[network]\nhost = "{two_machines["robot_ip"]}"\nbase_port = {base}\n')

    # without keys the robot PC's daemons do not start on a non-loopback address
    open_cfg = tmp_path / "open.toml"
    open_cfg.write_text(f'[network]\nhost = "{two_machines["robot_ip"]}"\nbase_port = {base}\n')
    refused = in_ns(two_machines["robot"], "daemons", "--sim", "--config", str(open_cfg))
    assert refused.returncode == 2 and "singulate keys" in refused.stderr

    daemons = subprocess.Popen(["ip", "netns", "exec", two_machines["robot"], sys.executable, "-m", "station.cli",
                                "daemons", "--sim", "--config", str(robot_cfg)], cwd=REPO,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 40
        while True:
            st = in_ns(two_machines["laptop"], "status", "--config", str(laptop), "--json", "--wait", "1.0")
            if st.returncode == 0 or time.monotonic() > deadline:
                break
            assert daemons.poll() is None, daemons.stderr.read()
        rows = {r["daemon"]: r for r in json.loads(st.stdout)}
        assert rows["franka"]["liveness"] == "alive", st.stdout + st.stderr

        def z(cfg):
            r = in_ns(two_machines["laptop"], "call", "franka", "status", "--config", str(cfg), "--timeout", "3")
            return json.loads(r.stdout)["pose"][2] if r.returncode == 0 else None

        z0 = z(laptop)
        assert z0 is not None
        for cfg, what in ((stranger, "a key not on the list"), (no_key, "no key")):
            moved = in_ns(two_machines["laptop"], "call", "franka", "move", "dz=-0.02", "--config", str(cfg),
                          "--timeout", "2", timeout=60)
            assert moved.returncode != 0, f"{what} moved the arm: {moved.stdout}"
            tap = in_ns(two_machines["laptop"], "tap", "arm", "--config", str(cfg), "--count", "1", "--timeout", "2")
            assert tap.returncode != 0 and not tap.stdout.strip(), f"{what} got the stream: {tap.stdout}"
            status = in_ns(two_machines["laptop"], "status", "--config", str(cfg), "--json", "--wait", "1.0")
            assert all(r["liveness"] == "gone" for r in json.loads(status.stdout or "[]")), what
        # and a client that skips our tools' own check: a bare ZeroMQ socket, no CURVE at all
        raw = subprocess.run(["ip", "netns", "exec", two_machines["laptop"], sys.executable, "-c", RAW_MOVE,
                              f"tcp://{two_machines['robot_ip']}:{base + 3}"], capture_output=True, text=True,
                             timeout=30)
        assert raw.stdout.strip() == "no reply", raw.stdout + raw.stderr
        assert z(laptop) == pytest.approx(z0), "the arm moved"
        ok = in_ns(two_machines["laptop"], "call", "franka", "move", "dz=-0.01", "--config", str(laptop), timeout=60)
        assert ok.returncode == 0, ok.stderr
        assert z(laptop) == pytest.approx(z0 - 0.01, abs=1e-3)
        tap = in_ns(two_machines["laptop"], "tap", "reskin", "--config", str(laptop), "--count", "1", "--timeout", "5")
        assert tap.returncode == 0 and "b[" in tap.stdout
    finally:
        daemons.terminate()
        try:
            daemons.wait(15)
        except subprocess.TimeoutExpired:
            daemons.kill()
            daemons.wait()
