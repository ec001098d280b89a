"""Importing the original lab's dataset layout, built here in a temp folder."""

import argparse
import json

import numpy as np
import pytest

from analysis.importer import import_cloth_reskin, parse_reskin_csv
from analysis.logs import read_logs
from analysis.verbs import import_cloth_reskin as verb


def _episode_rows(rng, layers, n_before=5, n_grasp=20, n_after=3, t0=1_600_000_000_000_000_000):
    labels = [0] * n_before + [layers + 1] * n_grasp + [0] * n_after
    n = len(labels)
    b = rng.normal(0, 500, size=(n, 15))
    t = t0 + np.arange(n) * 10_000_000  # 10 ms in ns
    return np.column_stack([b, labels, t])


def _write(path, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, rows)  # numpy defaults, like the original lab


@pytest.fixture
def dataset(tmp_path):
    rng = np.random.default_rng(0)
    root = tmp_path / "cloth_dataset"
    rows = {}
    for layers, cls in [(0, "0cloth_norub_auto_robot"), (1, "1cloth-openloop"), (2, "2cloth-openloop"),
                        (3, "3cloth-openloop")]:
        for ep in range(2):
            r = _episode_rows(rng, layers)
            rows[(cls, ep)] = r
            _write(root / cls / f"episode_{ep}" / "reskin_data.csv", r)
            _write(root / cls / f"episode_{ep}" / "reskin_data_cmd.csv", r[:3])  # ignored
    # A CSV with 16 columns on line 7: that row is reported, the rest kept.
    bad = root / "1cloth-openloop" / "episode_1" / "reskin_data.csv"
    lines = bad.read_text().splitlines()
    lines[6] = " ".join(lines[6].split()[:16])
    bad.write_text("\n".join(lines) + "\n")
    # An episode whose file is entirely 16-column: skipped, named.
    _write(root / "2cloth-openloop" / "episode_9" / "reskin_data.csv", _episode_rows(rng, 2)[:, 1:])
    # Non-numeric value.
    nn = root / "3cloth-openloop" / "episode_1" / "reskin_data.csv"
    lines = nn.read_text().splitlines()
    lines[10] = lines[10].replace(lines[10].split()[3], "abc", 1)
    nn.write_text("\n".join(lines) + "\n")
    # Empty episode (only no-contact rows).
    _write(root / "0cloth_norub_auto_robot" / "episode_7" / "reskin_data.csv", _episode_rows(rng, 0, n_grasp=0))
    return root, rows


def test_import_builds_one_session_with_episodes_labels_and_baselines(dataset, tmp_path):
    root, rows = dataset
    report = import_cloth_reskin(root, tmp_path / "logs", cloth="gray_towel")
    assert report.found == 10 and report.episodes == 8 and report.skipped_episodes == 2
    assert report.by_label == {0: 2, 1: 2, 2: 2, 3: 2}
    logs = read_logs(tmp_path / "logs")
    assert len(logs.sessions) == 1 and not logs.problems
    eps = {e.record["source"]: e for e in logs.episodes()}
    assert len(eps) == 8
    good = eps["2cloth-openloop/episode_0"]
    src = rows[("2cloth-openloop", 0)]
    assert good.label == 2 and good.intended_layers == 2 and good.cloth == "gray_towel"
    np.testing.assert_array_equal(good.readings["b"], src[5:25, :15].astype(np.float32))
    assert good.readings["b"].dtype == np.float32 and good.readings["temp"].shape == (20, 5)
    assert np.isnan(good.readings["temp"]).all()
    assert good.baseline["b"].shape == (8, 15)  # 5 before + 3 after
    np.testing.assert_allclose(good.readings["t_mono"], src[5:25, 16] / 1e9)
    assert eps["0cloth_norub_auto_robot/episode_0"].label == 0
    assert eps["1cloth-openloop/episode_1"].n_readings == 19  # one bad row left out
    assert eps["3cloth-openloop/episode_1"].n_readings == 19


def test_import_reports_bad_rows_with_file_and_line(dataset, tmp_path):
    root, _ = dataset
    report = import_cloth_reskin(root, tmp_path / "logs")
    by_file = {}
    for p in report.problems:
        by_file.setdefault(p.file.split("cloth_dataset/")[1], []).append(p)
    p16 = by_file["1cloth-openloop/episode_1/reskin_data.csv"]
    assert [(p.offset_or_line, p.kind) for p in p16] == [(7, "line")]
    assert "16 columns, expected 17" in p16[0].message
    assert str(p16[0]).endswith("reskin_data.csv:7: 16 columns, expected 17 (row skipped)")
    nn = by_file["3cloth-openloop/episode_1/reskin_data.csv"]
    assert [p.offset_or_line for p in nn] == [11] and "'abc'" in nn[0].message
    all16 = by_file["2cloth-openloop/episode_9/reskin_data.csv"]
    assert len(all16) == 29 and "empty episode" in all16[-1].message
    assert "empty episode" in by_file["0cloth_norub_auto_robot/episode_7/reskin_data.csv"][0].message


def test_parse_keeps_good_rows_around_bad_ones(tmp_path):
    f = tmp_path / "reskin_data.csv"
    good = " ".join(["1.0"] * 17)
    f.write_text("\n".join([good, "1 2 3", good, "", good.replace("1.0", "x", 1), good,
                             good.replace("1.0", "nan", 1)]) + "\n")
    data, problems = parse_reskin_csv(f)
    assert data.shape == (3, 17)
    assert [p.offset_or_line for p in problems] == [2, 5, 7]
    assert "non-finite value 'nan'" in problems[2].message


def test_verb_prints_a_report_and_json(dataset, tmp_path, capsys):
    root, _ = dataset
    args = argparse.Namespace(dir=root, out=tmp_path / "out", logs=tmp_path / "unused", json=True,
                              cloth="gray_towel", operator="import", quiet=True)
    assert verb.run(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 8 and any(p["offset_or_line"] == 7 for p in out["problems"])
    args.json, args.dir = False, tmp_path / "nope"
    assert verb.run(args) == 1 and "nope" in capsys.readouterr().err


def test_interrupted_import_leaves_a_valid_session(dataset, tmp_path):
    root, _ = dataset

    def stop_after_three(done, total, report):
        if report.episodes == 3:
            raise KeyboardInterrupt

    report = import_cloth_reskin(root, tmp_path / "logs", progress=stop_after_three)
    assert report.interrupted and report.episodes == 3
    logs = read_logs(tmp_path / "logs")
    assert len(logs.episodes()) == 3 and not logs.problems


def test_ctrl_c_stops_after_the_current_episode(dataset, tmp_path):
    import os
    import signal

    root, _ = dataset

    def ctrl_c_after_two(done, total, report):
        if report.episodes == 2:
            os.kill(os.getpid(), signal.SIGINT)

    report = import_cloth_reskin(root, tmp_path / "logs", progress=ctrl_c_after_two)
    assert report.interrupted and report.episodes == 2
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    logs = read_logs(tmp_path / "logs")
    assert len(logs.episodes()) == 2 and not logs.problems
