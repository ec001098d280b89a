"""`singulate station --headless/--study` options parse together with the UI's own options."""

from pathlib import Path

from station.cli import build_parser
from station.options import normalize
from station.policies import FIXED_OPEN_LOOP


def parse(*argv):
    return build_parser("station").parse_args(["station", *argv])


def test_headless_options_parse_next_to_the_station_options():
    args = parse("--headless", "--auto-judge", "--k", "2", "--cloth", "white_towel",
                 "--methods", FIXED_OPEN_LOOP, "--trials", "3", "--seed", "9",
                 "--model", "m.npz", "--session", "night")
    normalize(args, operator="headless")
    assert args.headless and args.auto_judge and args.operator == "headless"
    assert args.k == [2] and args.cloth == ["white_towel"] and args.methods == [FIXED_OPEN_LOOP]
    assert (args.trials, args.seed, args.model, args.session) == (3, 9, Path("m.npz"), "night")
    assert isinstance(args.logs, Path) and isinstance(args.models, Path)


def test_several_cloths_run_one_experiment_each():
    # docs/simulator.md: `singulate station --study --k 1 2 --cloth gray_towel white_towel ...`
    args = parse("--study", "--k", "1", "2", "--cloth", "gray_towel", "white_towel")
    normalize(args, operator="study")
    assert args.cloth == ["gray_towel", "white_towel"] and args.k == [1, 2]


def test_study_through_the_cli_entry_prints_the_tables(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = parse("--study", "--methods", FIXED_OPEN_LOOP, "--trials", "2", "--seed", "1")
    assert args._run(args) == 0
    out = capsys.readouterr().out
    assert "Fixed-Open-Loop" in out and "2 simulated trials" in out
    assert (tmp_path / "models" / "tactile_knn.skops").is_file()  # bootstrapped for the newcomer


def test_headless_without_daemons_fails_with_one_line(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    from tests.helpers import free_base_port, write_sim_config
    write_sim_config(cfg, free_base_port())
    args = parse("--headless", "--config", str(cfg), "--models", str(tmp_path),
                 "--logs", str(tmp_path / "logs"))
    assert args._run(args) == 2
    assert "singulate daemons --sim" in capsys.readouterr().err


def test_operator_judged_headless_run_asks_for_each_outcome(tmp_path):
    import pytest

    from analysis.logs import read_logs
    from hw_daemons.config import load_config
    from station.headless import HeadlessError, run_headless
    from station.policies import FEEDBACK_TACTILE
    from tests.test_engine_fakes import FakeRig

    answers = iter(["x", "s", "l crumpled at the edge"])   # a bad key is asked again
    prompts = []

    def ask(prompt):
        prompts.append(prompt)
        return next(answers)
    table = run_headless(load_config(None), methods=[FIXED_OPEN_LOOP], trials_per_method=2,
                         seed=0, auto_judge=False, rig=FakeRig(simulated=False),
                         logs_dir=tmp_path, models_dir=tmp_path, session="by_hand", ask=ask,
                         say=lambda line: None)
    assert len(prompts) == 3 and table.rows[0].successes == 1
    trials = read_logs(tmp_path).trials()
    assert [(t.outcome, t.failure_type, t.note) for t in trials] == \
        [("success", None, ""), ("grasp_failure", "slipped", "crumpled at the edge")]
    with pytest.raises(HeadlessError, match="no classifier"):
        run_headless(load_config(None), methods=[FEEDBACK_TACTILE], auto_judge=False,
                     rig=FakeRig(simulated=False), logs_dir=tmp_path, models_dir=tmp_path / "none")


def test_headless_names_no_method_until_the_experiment_ends(tmp_path):
    import numpy as np

    from analysis.classifier import fit_model
    from hw_daemons.config import load_config
    from station.headless import run_headless
    from station.policies import TACTILE_METHODS
    from tests.test_engine_fakes import FakeRig

    (tmp_path / "m").mkdir()
    rng = np.random.default_rng(0)   # any model: the fake rig's trials end either way
    fit_model(rng.normal(size=(40, 15)), np.repeat([0, 1, 2, 3], 10)).save(tmp_path / "m" / "x.skops")
    said = []
    run_headless(load_config(None), methods=list(TACTILE_METHODS), trials_per_method=2, seed=0,
                 auto_judge=True, rig=FakeRig(), logs_dir=tmp_path, models_dir=tmp_path / "m",
                 session="h", say=said.append)
    trial_lines = [line for line in said if line.startswith("trial ")]
    assert len(trial_lines) == 6, said
    assert not any(m in line for line in trial_lines for m in TACTILE_METHODS)
    (reveal,) = [line for line in said if "methods:" in line]
    assert all(m in reveal for m in TACTILE_METHODS) and "finished" in reveal
