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


# -- every value checked at load (issue 9, item 9) --------------------------------

@pytest.mark.parametrize("text, key, needle", [
    ('[sim]\ncloth = "silk"\n', "sim.cloth", "not a known cloth"),
    ("[daemons.delta]\npublish_hz = 0\n", "daemons.delta.publish_hz", "must be > 0"),
    ('[logging]\nlevel = "loud"\n', "logging.level", "must be one of DEBUG"),
    ('[logging]\nfile = "no/such/folder/daemons.log"\n', "logging.file", "folder that does not exist"),
    ("[sim]\nseed = -5\n", "sim.seed", "must be 0 or more"),
    ("[sim]\nspeed = 0\n", "sim.speed", "must be > 0"),
    ("[sim]\nspeed = -1\n", "sim.speed", "must be > 0"),
    ("[sim]\nspeed = nan\n", "sim.speed", "must be a finite number"),
    ("[sim]\nstart = [0.45, 0.0]\n", "sim.start", "needs 3 numbers, got 2"),
    ("[sim]\nstart = [nan, 0.0, 0.26]\n", "sim.start", "finite"),
    ("[sim]\nstart = [0.45, 0.0, 0.05]\n", "sim.start", "below the table floor limits.z_min"),
    ("[daemons.franka]\nsim_max_velocity = nan\n", "daemons.franka.sim_max_velocity", "finite"),
    ("[daemons.franka]\nsim_max_acceleration = 0\n", "daemons.franka.sim_max_acceleration", "must be > 0"),
    ("[daemons.franka]\nspeed = 0.5\n", "daemons.franka.speed", "above limits.max_speed_factor"),
    ("[daemons.franka]\npublish_hz = 10\n", "daemons.franka.publish_hz", "must be >= 50"),
    ("[network]\nbase_port = 70000\n", "network.base_port", "must be 1-65526"),
    ('[network]\nhost = "tcp://10.0.0.2"\n', "network.host", "host name or address"),
    ("[network]\nbase_port = -1\n", "network.base_port", "must be 1-65526"),
    ("[network]\nbase_port = 65530\n", "network.base_port", "at most 65535"),
    ("[limits]\nz_min = -inf\n", "limits.z_min", "finite"),
    ("[limits]\nz_min = 0.7\n", "limits.z_min", "below limits.z_max"),
    ("[heights]\nopen_loop = [0.237, 0.235]\n", "heights.open_loop", "layers 1, 2, 3"),
    ("[heights]\nrandom_range = [0.239, 0.233]\n", "heights.random_range", "low < high"),
    ("[heights]\nmax_attempts = 0\n", "heights.max_attempts", ">= 1"),
    ("[heights]\nfeedback_start = 0.05\n", "heights.feedback_start", "every grasp there would be refused"),
    ("[heights]\nincrement = 0.003\n", "heights.increment", "here it is 'heights.step'"),
    ('[daemons.reskin]\npub = "tcp://127.0.0.1:70000"\n', "daemons.reskin.pub", "outside 1-65535"),
    ('[daemons.reskin]\ncmd = "udp://x"\n', "daemons.reskin.cmd", "tcp://HOST:PORT"),
    ('[daemons.delta]\npub = "tcp://127.0.0.1:5550"\n', "daemons.delta.pub", "as daemons.reskin.pub does"),
    ('[daemons.reskin]\nbackend = "serial"\nport = ""\n', "daemons.reskin.port", "is empty"),
    ('[daemons.reskin]\nformat = "hex"\n', "daemons.reskin.format", "binary, ascii"),
    ("[daemons.camra]\nenabled = true\n", "daemons.camra", "unknown key"),
    ("[simulation]\nseed = 1\n", "simulation", "did you mean 'sim'"),
])
def test_every_bad_value_is_one_line_naming_key_and_file(tmp_path, text, key, needle):
    p = tmp_path / "lab.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert "lab.toml" in msg and key in msg and needle in msg, msg
    assert "\n" not in msg


def test_a_bad_override_names_the_command_line_and_changes_nothing():
    cfg = load_config(sim=True)
    for key, value, needle in (("sim.speed", 0.0, "must be > 0"), ("sim.cloth", "silk", "known cloth"),
                               ("network.base_port", 70000, "65526")):
        with pytest.raises(ConfigError, match=f"command line: '{key}' = .*{needle}"):
            cfg.set(key, value)
    assert cfg.sim.speed == 1.0 and cfg.sim.cloth == "gray_towel" and cfg.network.base_port == 5550


@pytest.mark.parametrize("argv, needle", [
    (["--speed", "0"], "'sim.speed' = 0.0 must be > 0"),
    (["--cloth", "silk"], "'sim.cloth' = 'silk' is not a known cloth"),
    (["--seed", "-5"], "'sim.seed' = -5 must be 0 or more"),
    (["--base-port", "0"], "'network.base_port' = 0 must be 1-65526"),   # 0 is a value, not "not given"
])
def test_daemons_command_line_overrides_give_one_line_not_a_traceback(capsys, argv, needle):
    from hw_daemons.cli import CONFIG, add_daemons_arguments, run_daemons
    import argparse

    p = argparse.ArgumentParser(parents=[CONFIG])        # --config/--sim/--base-port, as `singulate daemons`
    add_daemons_arguments(p)
    args = p.parse_args(["--sim", "--base-port", "47110", *argv])
    assert run_daemons(args) == 2                       # before any daemon starts
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and err.count("\n") == 1


# -- typed sections, defaults in one place (issue 10) ----------------------------------

def test_typed_sections_and_dotted_access_agree():
    cfg = load_config(sim=True)
    assert cfg.sim.start == (0.45, 0.0, 0.26) and cfg["sim.start"] == [0.45, 0.0, 0.26]
    assert cfg.heights.step == cfg["heights.step"] == cfg.get("heights.step") == 0.002
    assert cfg.limits.z_min == 0.108 and cfg.section("limits")["z_min"] == 0.108
    assert cfg.daemon("franka").speed == cfg["daemons.franka.speed"]
    assert cfg.section("daemons.reskin")["pub"] == "tcp://127.0.0.1:5550"
    assert cfg.get("no.such.key", 7) == 7


def test_every_grasp_protocol_key_is_settable_from_toml(tmp_path):
    from station.policies import Heights

    p = tmp_path / "h.toml"
    p.write_text("[heights]\nno_layer = 0.25\nepisode_jitter = 0.001\nopen_loop = [0.24, 0.236, 0.23]\n"
                 "random_range = [0.23, 0.241]\nfeedback_start = 0.24\nstep = 0.003\nmax_attempts = 4\n"
                 "d_slide = 0.05\nd_lift = 0.01\nfinal_lift = 0.03\n")
    cfg = load_config(p)
    h = cfg.heights
    assert (h.no_layer, h.episode_jitter, h.open_loop, h.random_low, h.random_high) == \
        (0.25, 0.001, {1: 0.24, 2: 0.236, 3: 0.23}, 0.23, 0.241)
    assert (h.feedback_start, h.step, h.max_attempts, h.d_slide, h.d_lift, h.final_lift) == \
        (0.24, 0.003, 4, 0.05, 0.01, 0.03)
    assert Heights is type(h)
    assert Heights.from_config(cfg.to_dict()) == h       # the engine reads the plain dict
    assert Heights.from_config(cfg) == h


def test_default_config_toml_is_generated_from_the_dataclasses():
    from hw_daemons.config import DEFAULTS_FILE, defaults_toml

    assert DEFAULTS_FILE.read_text() == defaults_toml(), \
        "regenerate: .venv/bin/python -m hw_daemons.config > hw_daemons/default_config.toml"
    assert load_config(DEFAULTS_FILE).to_dict() == load_config().to_dict()


def test_demo_config_is_written_by_a_toml_library_and_reads_back(tmp_path):
    from station.launch import write_demo_config

    user = tmp_path / "user.toml"
    user.write_text('[daemons.franka]\nhost = "robot \\"7\\" \\u00b5"\n[heights]\nstep = 0.003\n')
    out = write_demo_config(tmp_path / "demo.toml", str(user), speed=4.0, base_port=41000)
    cfg = load_config(out, sim=True)
    assert cfg.daemon("franka").host == 'robot "7" \u00b5' and cfg.heights.step == 0.003
    assert cfg.sim.speed == 4.0 and cfg.network.base_port == 41000
    with pytest.raises(ConfigError, match="command line: 'sim.speed'"):
        write_demo_config(tmp_path / "bad.toml", str(user), speed=0.0, base_port=None)


def test_a_huge_height_is_named_in_one_short_line(tmp_path):
    # found by the config fuzz test: the value was printed with all its 220 digits
    p = tmp_path / "lab.toml"
    p.write_text("[heights]\nepisode_jitter = 1e221\n")
    with pytest.raises(ConfigError) as err:
        load_config(p)
    msg = str(err.value)
    assert str(p) in msg and "episode_jitter" in msg and len(msg) - len(str(p)) < 150, msg
