"""`singulate demo` / `singulate station` options and the demo's config."""

from __future__ import annotations

import argparse
import tomllib

import pytest

from station.launch import (add_demo_arguments, add_station_arguments, describe_session,
                            write_demo_config)


def test_demo_and_station_options_with_a_parser_that_already_has_config():
    demo = argparse.ArgumentParser()
    demo.add_argument("--config")           # the lead's CLI may define it globally
    add_demo_arguments(demo)
    args = demo.parse_args(["--speed", "4", "--base-port", "17000", "--session", "day1"])
    assert (args.speed, args.base_port, args.session, args.logs, args.models) == \
        (4.0, 17000, "day1", "logs", "models")
    station = argparse.ArgumentParser()
    add_station_arguments(station)
    args = station.parse_args(["--config", "robot.toml", "--cloth", "white_towel"])
    assert args.config == "robot.toml" and args.cloth == "white_towel"
    with pytest.raises(SystemExit):
        station.parse_args(["--speed", "4"])   # only the demo has a simulated clock


def test_demo_config_keeps_the_users_keys_and_overrides_port_and_speed(tmp_path):
    user = tmp_path / "lab.toml"
    user.write_text('[sim]\nseed = 7\ncloth = "white_towel"\nstart = [0.45, 0.0, 0.26]\n'
                    '[heights]\nstep = 0.003\n')
    out = write_demo_config(tmp_path / "demo.toml", str(user), speed=3.0, base_port=18000)
    data = tomllib.loads(out.read_text())
    assert data["sim"] == {"seed": 7, "cloth": "white_towel", "start": [0.45, 0.0, 0.26], "speed": 3.0}
    assert data["heights"]["step"] == 0.003 and data["network"]["base_port"] == 18000

    from hw_daemons.config import load_config
    config = load_config(out, sim=True)
    assert config.endpoint("reskin", "pub") == "tcp://127.0.0.1:18000"


def test_describe_session_counts_episodes_and_trials(tmp_path):
    from station.engine import Engine
    from tests.test_engine_fakes import FakeModel, FakeRig

    engine = Engine.create(tmp_path, FakeRig(), cloth="gray_towel", operator="ana", model=FakeModel())
    engine.collect_episode(1)
    engine.collect_episode(2)
    engine.start_experiment(1, trials_per_method=1)
    engine.begin_trial()
    path = engine.log.path
    engine.close()
    text = describe_session(path)
    assert text == "cloth gray_towel, operator ana: 2 episodes, 1 trials started, 0 with an outcome"
