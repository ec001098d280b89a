"""The TOML config: defaults, overrides, and errors that name the key and the file."""

import pytest

from hw_daemons.config import ConfigError, load_config


def test_defaults_bind_loopback_and_give_every_daemon_two_ports():
    cfg = load_config(sim=True)
    eps = [cfg.endpoint(n, k) for n in cfg.daemons for k in ("pub", "cmd")]
    assert all(e.startswith("tcp://127.0.0.1:") for e in eps)
    assert len(set(eps)) == len(eps)
    assert set(cfg.daemons) >= {"reskin", "franka", "delta", "world"}
    assert all(cfg[f"daemons.{n}.backend"] == "sim" for n in ("reskin", "franka", "delta"))


def test_real_config_has_no_world_daemon(tmp_path):
    p = tmp_path / "robot.toml"
    p.write_text('[daemons.reskin]\nport = "/dev/ttyACM0"\n')
    cfg = load_config(p)
    assert "world" not in cfg.daemons and cfg["daemons.reskin.port"] == "/dev/ttyACM0"
    assert cfg["daemons.reskin.backend"] == "serial"


def test_base_port_moves_every_endpoint(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[network]\nbase_port = 7000\n")
    cfg = load_config(p, sim=True)
    assert cfg.endpoint("reskin", "pub") == "tcp://127.0.0.1:7000"
    cfg.set("network.base_port", 8000)
    assert cfg.endpoint("franka", "cmd") == "tcp://127.0.0.1:8003"


def test_explicit_endpoint_wins(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[daemons.reskin]\npub = "tcp://0.0.0.0:9999"\n')
    cfg = load_config(p, sim=True)
    assert cfg["daemons.reskin.pub"] == "tcp://0.0.0.0:9999"
    assert cfg.endpoint("reskin", "pub") == "tcp://127.0.0.1:9999"  # clients connect via loopback


@pytest.mark.parametrize("text, needle", [
    ("[sim]\nsped = 2.0\n", "unknown key 'sim.sped'"),
    ("[sim]\nspeed = 'fast'\n", "'sim.speed' = 'fast' should be float"),
    ("[network]\nbase_port = true\n", "'network.base_port'"),
    ("sim = 3\n", "'sim' must be a table"),
    ("[sim\n", "not valid TOML"),
])
def test_bad_config_names_key_and_file(tmp_path, text, needle):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert needle in str(e.value) and "bad.toml" in str(e.value)


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.toml")


def test_int_is_accepted_for_a_float_key(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[sim]\nspeed = 4\n")
    assert load_config(p)["sim.speed"] == 4.0
