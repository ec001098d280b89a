"""`singulate demo` / `singulate station` options and the demo's config."""

from __future__ import annotations

import tomllib

import pytest

from station.cli import build_parser
from station.launch import describe_session, write_demo_config


def test_demo_and_station_options():
    args = build_parser("demo").parse_args(["demo", "--speed", "4", "--base-port", "17000",
                                            "--session", "day1"])
    assert (args.speed, args.base_port, args.session, args.logs, args.models) == \
        (4.0, 17000, "day1", None, "models")      # --logs: each runner has its default
    args = build_parser("station").parse_args(["station", "--config", "robot.toml",
                                               "--cloth", "white_towel"])
    assert args.config == "robot.toml" and args.cloth == ["white_towel"]
    with pytest.raises(SystemExit):
        build_parser("station").parse_args(["station", "--speed", "4"])   # only the demo has a simulated clock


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
    engine.collection.collect_episode(1)
    engine.collection.collect_episode(2)
    engine.experiments.start_experiment(1, trials_per_method=1)
    engine.experiments.begin_trial()
    path = engine.log.path
    engine.close()
    text = describe_session(path)
    assert text == "cloth gray_towel, operator: ana; 2 episodes, 1 trial started, 0 with an outcome"
