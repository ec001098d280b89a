"""Results tables on hand-made trial records whose numbers were computed by hand."""

import argparse
import json

import pytest

from analysis.logs import SessionLog
from analysis.results import results_from_records, results_table
from analysis.stats import fisher_exact, mean_std, wilson_interval
from analysis.verbs import tables


def test_wilson_known_values():
    lo, hi = wilson_interval(6, 10)
    assert lo == pytest.approx(0.3127, abs=1e-4) and hi == pytest.approx(0.8318, abs=1e-4)
    lo, hi = wilson_interval(10, 10)
    assert lo == pytest.approx(0.7225, abs=1e-4) and hi == 1.0
    assert wilson_interval(0, 10)[0] == 0.0
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(11, 10)


def test_fisher_known_values():
    # 10/10 vs 6/10: (210 + 210) / C(20, 16) = 420 / 4845
    assert fisher_exact(10, 0, 6, 4) == pytest.approx(420 / 4845)
    assert round(fisher_exact(10, 0, 6, 4), 4) == 0.0867
    assert fisher_exact(5, 5, 5, 5) == pytest.approx(1.0)
    # 8/10 vs 3/10 (paper, white towel): R's fisher.test gives 0.06978
    assert fisher_exact(8, 2, 3, 7) == pytest.approx(0.06978, abs=1e-5)
    assert fisher_exact(0, 0, 0, 0) == 1.0
    with pytest.raises(ValueError, match="cell b"):
        fisher_exact(1, -1, 2, 3)


def test_mean_std_is_sample_std():
    m, s = mean_std([3, 3, 4, 2, 5, 3, 2, 3, 4, 2])
    assert m == pytest.approx(3.1) and s == pytest.approx((8.9 / 9) ** 0.5)


FT_ATTEMPTS = [3, 3, 4, 2, 5, 3, 2, 3, 4, 2]


def _records():
    """Gray towel, k = 1: FT 10/10, Fixed 6/10, Random-Tactile 6/10 after one correction."""
    recs = [{"type": "session", "id": 0, "session_id": "s", "cloth": "gray_towel"}]
    rid = [1]

    def add(rec):
        recs.append({"id": rid[0], "t_wall": 0.0, **rec})
        rid[0] += 1

    def trial(tid, method, outcome, failure_type=None, attempts=1):
        add({"type": "trial_start", "trial": tid, "experiment": "e1", "index": 0, "target_k": 1,
             "cloth": "gray_towel", "method": method, "block": 0})
        for n in range(1, attempts + 1):
            add({"type": "attempt", "trial": tid, "n": n, "height_m": 0.239, "decision": 1,
                 "action": "lift" if n == attempts else "deeper"})
        if outcome is not None:
            add({"type": "outcome", "trial": tid, "outcome": outcome, "failure_type": failure_type,
                 "note": "", "attempts": attempts})

    add({"type": "experiment", "experiment": "e1", "target_k": 1, "cloth": "gray_towel",
         "methods": ["Fixed-Open-Loop", "Random-Tactile", "Feedback-Tactile"], "trials_per_method": 10,
         "seed": 0})
    for i, a in enumerate(FT_ATTEMPTS):
        trial(f"ft{i}", "Feedback-Tactile", "success", attempts=a)
    for i in range(10):
        trial(f"fo{i}", "Fixed-Open-Loop", "success" if i < 6 else "grasp_failure",
              None if i < 6 else "wrong_layers")
    kinds = ["success"] * 5 + ["grasp_failure"] * 3 + ["prediction_failure"] * 2
    for i, kind in enumerate(kinds):
        ft = {"success": None, "grasp_failure": "slipped", "prediction_failure": "premature"}[kind]
        trial(f"rt{i}", "Random-Tactile", kind, ft, attempts=2)
    add({"type": "outcome_correction", "trial": "rt5", "outcome": "success", "failure_type": None, "note": "video"})
    trial("rt-int", "Random-Tactile", None)
    add({"type": "trial_interrupted", "trial": "rt-int", "reason": "e-stop"})
    trial("ft-ab", "Feedback-Tactile", None)
    add({"type": "trial_aborted", "trial": "ft-ab", "reason": "cloth fell"})
    return recs


def test_results_numbers_by_hand():
    table = results_from_records(_records())
    rows = {r.method: r for r in table.rows}
    assert [r.method for r in table.rows] == ["Fixed-Open-Loop", "Random-Tactile", "Feedback-Tactile"]
    ft, fo, rt = rows["Feedback-Tactile"], rows["Fixed-Open-Loop"], rows["Random-Tactile"]
    assert (ft.successes, ft.n, ft.prediction_failures, ft.grasp_failures) == (10, 10, 0, 0)
    assert ft.attempts_mean == pytest.approx(3.1) and ft.attempts_std == pytest.approx(0.99443, abs=1e-5)
    assert ft.p_vs_reference is None and ft.not_completed == {"aborted": 1}
    assert (fo.successes, fo.n, fo.grasp_failures) == (6, 10, 4) and fo.fixed
    assert fo.p_vs_reference == pytest.approx(0.0867, abs=1e-4)
    assert (fo.wilson_low, fo.wilson_high) == pytest.approx((0.3127, 0.8318), abs=1e-4)
    # Corrected: rt5 grasp failure -> success.
    assert (rt.successes, rt.n, rt.prediction_failures, rt.grasp_failures) == (6, 10, 2, 2)
    assert rt.failure_types == {"grasp_failure:slipped": 2, "prediction_failure:premature": 2}
    assert rt.attempts_mean == 2.0 and rt.attempts_std == 0.0
    assert rt.p_vs_reference == pytest.approx(0.0867, abs=1e-4)
    assert sorted((t["trial"], t["status"]) for t in table.not_completed) == [
        ("live/ft-ab", "aborted"), ("live/rt-int", "interrupted")]


def test_renderings_show_the_paper_cells(tmp_path):
    table = results_from_records(_records())
    text = tables.render(table, "terminal")
    assert "10/10" in text and "3.1 ± 1.0" in text and "1 (fixed)" in text and "0.087" in text
    assert "[0.31, 0.83]" in text and "interrupted: e-stop" in text
    md = tables.render(table, "markdown")
    assert md.splitlines()[0].startswith("| Cloth | k | Method")
    tex = tables.render(table, "latex")
    assert r"\toprule" in tex and r"\bottomrule" in tex and r"3.1$\pm$1.0" in tex and "gray\\_towel" in tex
    assert r"\textbf{10/10}" in tex and r"\multirow{3}{*}{gray\_towel}" in tex
    assert "Fixed-Open-Loop & 6/10 & [0.31, 0.83] & 0.087 & - & 4/10 & 1 (fixed)" in tex
    csv_text = tables.render(table, "csv")
    assert csv_text.splitlines()[0].startswith("cloth,target_k,method,n,successes")
    assert len(csv_text.splitlines()) == 4


def test_tables_verb_reads_a_log_folder(tmp_path, capsys):
    with SessionLog.create(tmp_path, cloth="gray_towel", operator="o") as log:
        for rec in _records()[1:]:
            log.append({k: v for k, v in rec.items() if k not in ("id",)})
    args = argparse.Namespace(logs=tmp_path, json=True, format="terminal", reference="Feedback-Tactile",
                              cloth=None, k=1)
    assert tables.run(args) == 0
    out = json.loads(capsys.readouterr().out)
    ft = [r for r in out["rows"] if r["method"] == "Feedback-Tactile"][0]
    assert ft["successes"] == 10 and out["problems"] == []
    args.json, args.format = False, "markdown"
    assert tables.run(args) == 0
    assert "| gray_towel | 1 | Random-Tactile | 6/10 |" in capsys.readouterr().out
    args.logs = tmp_path / "missing"
    assert tables.run(args) == 1
    assert "missing" in capsys.readouterr().err


def test_results_table_from_logset_trials_equals_live(tmp_path):
    with SessionLog.create(tmp_path, cloth="gray_towel", operator="o") as log:
        for rec in _records()[1:]:
            log.append({k: v for k, v in rec.items() if k != "id"})
    from analysis.logs import read_logs

    offline = results_table(read_logs(tmp_path).trials())
    live = results_from_records(log.records)
    assert [(r.method, r.successes, r.n, r.p_vs_reference) for r in offline.rows] == \
        [(r.method, r.successes, r.n, r.p_vs_reference) for r in live.rows]


def test_intervals_and_tests_are_scipys():
    from scipy import stats as sps

    for s, n in [(0, 1), (1, 1), (3, 7), (6, 10), (95, 100), (0, 30)]:
        ci = sps.binomtest(s, n).proportion_ci(method="wilson")
        lo, hi = wilson_interval(s, n)
        assert lo == pytest.approx(max(0.0, ci.low), abs=1e-12) and hi == pytest.approx(min(1.0, ci.high), abs=1e-12)
    for table in [(10, 0, 6, 4), (8, 2, 3, 7), (0, 5, 5, 0), (3, 97, 12, 88)]:
        a, b, c, d = table
        assert fisher_exact(*table) == pytest.approx(sps.fisher_exact([[a, b], [c, d]]).pvalue, rel=1e-12)
