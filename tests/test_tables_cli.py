"""The verbs through the `singulate analysis` dispatcher: arguments parse, exit codes, output."""

import json

from analysis import cli
from analysis.logs import SessionLog


def _logs(tmp_path):
    with SessionLog.create(tmp_path, cloth="gray_towel", operator="o") as log:
        for i, (method, outcome) in enumerate([("Feedback-Tactile", "success")] * 3
                                              + [("Random-Tactile", "prediction_failure")] * 2):
            log.append({"type": "trial_start", "trial": i, "method": method, "cloth": "gray_towel", "target_k": 2})
            log.append({"type": "attempt", "trial": i, "n": 1, "height_m": 0.239, "decision": 2, "action": "lift"})
            log.append({"type": "outcome", "trial": i, "outcome": outcome,
                        "failure_type": None if outcome == "success" else "exhausted"})
    return tmp_path


def test_tables_formats_through_the_dispatcher(tmp_path, capsys):
    d = _logs(tmp_path)
    assert cli.main(["tables", "--logs", str(d), "--format", "csv"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("cloth,target_k,method") and len(lines) == 3
    assert cli.main(["tables", "--logs", str(d), "--json", "--k", "2"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    rt = [r for r in rows if r["method"] == "Random-Tactile"][0]
    assert (rt["successes"], rt["n"], rt["prediction_failures"]) == (0, 2, 2)
    assert abs(rt["p_vs_reference"] - 0.1) < 1e-12  # 0/2 vs 3/3: 1 / C(5, 3)
    assert rt["attempts_mean"] == 1.0


def test_summary_and_plot_through_the_dispatcher(tmp_path, capsys):
    d = _logs(tmp_path)
    assert cli.main(["summary", "--logs", str(d), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["trials"]["total"] == 5
    png = tmp_path / "s.png"
    assert cli.main(["plot", "success", "--logs", str(d), "--save", str(png), "--width", "80", "--height", "20"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Feedback-Tactile" in capsys.readouterr().out
    assert cli.main(["plot", "episode", "3", "--logs", str(d)]) == 1
    assert "no episode '3'" in capsys.readouterr().err
