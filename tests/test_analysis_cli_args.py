"""The analysis verbs as a new user types them: bad arguments get one line and a non-zero exit,
filters that match nothing say what there is, pipes get plain text and may close early."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from analysis.logs import SessionLog
from tests.helpers import REPO


def singulate(*args, cwd=REPO, stdout=subprocess.PIPE, timeout=120):
    return subprocess.run([sys.executable, "-m", "station.cli", "analysis", *map(str, args)], cwd=cwd,
                          stdout=stdout, stderr=subprocess.PIPE, text=True, timeout=timeout)


def one_line_error(r, *words):
    assert r.returncode != 0, r.stdout
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for w in words:
        assert w in lines[0], lines[0]
    assert "Traceback" not in r.stderr


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Labelled episodes and finished trials: gray towel, k = 1 and 2, three methods."""
    root = tmp_path_factory.mktemp("cli") / "logs"
    rng = np.random.default_rng(0)
    with SessionLog.create(root, cloth="gray_towel", operator="test") as log:
        for label in (0, 1, 2, 3) * 3:
            n = 30
            log.append({"type": "episode", "cloth": "gray_towel", "intended_layers": label, "label": label,
                        "height_m": 0.235, "t_close": 0.0, "t_open": 1.0,
                        "readings": {"b": rng.normal(50 * label, 2, (n, 15)).astype(np.float32),
                                     "temp": np.full((n, 5), 25, np.float32), "t_mono": np.arange(n, dtype=float),
                                     "t_wall": np.arange(n, dtype=float)},
                        "baseline": {"b": rng.normal(0, 2, (5, 15)).astype(np.float32),
                                     "temp": np.full((5, 5), 25, np.float32), "t_mono": np.arange(5.0),
                                     "t_wall": np.arange(5.0)}})
        log.append({"type": "experiment", "experiment": "e1", "target_k": 1, "cloth": "gray_towel",
                    "methods": ["Fixed-Open-Loop", "Feedback-Tactile"], "trials_per_method": 2, "seed": 0})
        t = 0
        for k, method, attempts, outcome in ((1, "Feedback-Tactile", 3, "success"),
                                              (1, "Feedback-Tactile", 2, "success"),
                                              (1, "Fixed-Open-Loop", 1, "grasp_failure"),
                                              (2, "Random-Tactile", 5, "success")):
            t += 1
            log.append({"type": "trial_start", "trial": f"t{t}", "experiment": "e1", "index": t, "target_k": k,
                        "cloth": "gray_towel", "method": method, "block": 0})
            for n in range(1, attempts + 1):
                log.append({"type": "attempt", "trial": f"t{t}", "n": n, "height_m": 0.239, "decision": k,
                            "action": "lift" if n == attempts else "deeper"})
            log.append({"type": "outcome", "trial": f"t{t}", "outcome": outcome,
                        "failure_type": None if outcome == "success" else "wrong_layers", "attempts": attempts})
    return root


@pytest.fixture(scope="module")
def empty_logs(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli_empty") / "logs"
    SessionLog.create(root, cloth="gray_towel", operator="test").close()
    return root


@pytest.mark.parametrize("argv, words", [
    (["train", "--k", "0"], ["--k", "0"]),
    (["cv", "--k", "0"], ["--k", "0"]),
    (["cv", "--folds", "0"], ["--folds"]),
    (["cv", "--test-fraction", "1.5"], ["--test-fraction"]),
    (["train", "--train-fraction", "0"], ["--train-fraction"]),
    (["plot", "success", "--width", "5", "--height", "2"], ["--width"]),
    (["plot", "success", "--height", "2"], ["--height"]),
    (["tables", "--reference", "Bogus"], ["--reference", "Bogus"]),
    (["summary", "--max-problems", "-1"], ["--max-problems"]),
])
def test_bad_arguments_get_one_line_and_a_non_zero_exit(logs, argv, words):
    one_line_error(singulate(*argv, "--logs", logs), *words)


def test_train_does_not_create_a_missing_folder_for_out(logs, tmp_path):
    r = singulate("train", "--logs", logs, "--out", tmp_path / "nowhere" / "x.skops")
    one_line_error(r, "nowhere", "does not exist")
    assert not (tmp_path / "nowhere").exists()


@pytest.mark.parametrize("filt, says", [(["--k", "3"], "k = 1, 2"), (["--cloth", "white_towel"], "gray_towel")])
def test_a_filter_that_matches_nothing_says_what_there_is(logs, filt, says):
    for verb in (["tables"], ["plot", "success"]):
        r = singulate(*verb, "--logs", logs, *filt)
        one_line_error(r, "No trials match", says)
        assert "No trials in these logs" not in r.stdout + r.stderr


@pytest.mark.parametrize("fmt", ["terminal", "markdown", "csv", "latex"])
def test_tables_without_trials_say_so_in_every_format(empty_logs, fmt):
    one_line_error(singulate("tables", "--logs", empty_logs, "--format", fmt), "No trials in these logs")


def test_one_trial_has_no_spread_and_says_n_1(logs):
    r = singulate("tables", "--logs", logs, "--k", "2")
    assert r.returncode == 0, r.stderr
    row = next(line for line in r.stdout.splitlines() if "Random-Tactile" in line)
    assert "5.0 (n = 1)" in row and "±" not in row


def test_plot_into_a_pipe_has_no_colour_codes(logs):
    r = singulate("plot", "success", "--logs", logs)
    assert r.returncode == 0, r.stderr
    assert "Feedback-Tactile" in r.stdout and "\x1b[" not in r.stdout


@pytest.mark.parametrize("argv", [
    ["summary"], ["tables"], ["tables", "--format", "csv"], ["plot", "success"], ["cv", "--folds", "2", "--json"],
    ["train", "--train-fraction", "1", "--json", "--out", "{tmp}/m.skops"],
])
def test_every_verb_handles_a_closed_pipe_quietly(logs, tmp_path, argv):
    read_end, write_end = os.pipe()
    os.close(read_end)                       # the reader is gone before the first line (`| head -0`)
    try:
        r = singulate(*[a.replace("{tmp}", str(tmp_path)) for a in argv], "--logs", logs, stdout=write_end)
    finally:
        os.close(write_end)
    assert r.returncode == 0, r.stderr
    assert not any(w in r.stderr for w in ("Traceback", "BrokenPipe", "Exception", "Error")), r.stderr


def test_cv_compare_estimates_the_time_left_per_model(logs):
    r = singulate("cv", "--logs", logs, "--folds", "3", "--compare")
    assert r.returncode == 0, r.stderr
    progress = r.stderr.splitlines()
    for kind in ("knn", "svm", "lr", "rf"):     # each model's folds counted and timed on their own
        assert any(line.startswith(f"cv {kind}: ") and "/3 folds" in line for line in progress), progress
