"""`singulate analysis summary`: counts after corrections, problems with file and place."""

import argparse
import json

import numpy as np

from analysis.logs import SessionLog
from analysis.verbs import summary


def _make(tmp_path):
    with SessionLog.create(tmp_path, cloth="gray_towel", operator="ana") as log:
        ids = [log.append({"type": "episode", "cloth": "gray_towel", "label": k,
                           "readings": {"b": np.zeros((10, 15), np.float32)}}) for k in (0, 1, 1, 2)]
        log.append({"type": "episode", "cloth": "white_towel", "label": 3,
                    "readings": {"b": np.zeros((4, 15), np.float32)}})
        log.append({"type": "label", "episode": ids[1], "label": 2})
        log.append({"type": "discard", "episode": ids[0], "reason": "slipped"})
        log.append({"type": "label", "episode": 999, "label": 1})
        log.append({"type": "trial_start", "trial": "t1", "method": "Feedback-Tactile", "cloth": "gray_towel",
                    "target_k": 1})
        log.append({"type": "outcome", "trial": "t1", "outcome": "grasp_failure", "failure_type": "slipped"})
        log.append({"type": "outcome_correction", "trial": "t1", "outcome": "success", "failure_type": None})
        log.append({"type": "trial_start", "trial": "t2", "method": "Random-Tactile", "cloth": "gray_towel",
                    "target_k": 1})
        log.append({"type": "trial_interrupted", "trial": "t2", "reason": "power"})
    return log


def test_summary_counts_after_corrections(tmp_path, capsys):
    log = _make(tmp_path)
    args = argparse.Namespace(logs=tmp_path, json=True, max_problems=50)
    assert summary.run(args) == 0
    out = json.loads(capsys.readouterr().out)
    ep = out["episodes"]
    assert ep["by_cloth_and_label"] == {"gray_towel": {"1": 1, "2": 2}, "white_towel": {"3": 1}}
    assert ep["discarded_by_cloth_and_label"] == {"gray_towel": {"0": 1}}
    assert ep["total"] == 4 and ep["discarded"] == 1 and ep["relabeled"] == 1 and ep["readings"] == 34
    assert out["trials"]["by_method_and_outcome"] == {"Feedback-Tactile": {"success": 1},
                                                      "Random-Tactile": {"interrupted": 1}}
    assert len(out["problems"]) == 1
    p = out["problems"][0]
    assert p["file"] == str(log.file) and isinstance(p["offset_or_line"], int) and "999" in p["message"]


def test_summary_text_names_problems(tmp_path, capsys):
    log = _make(tmp_path)
    with open(log.file, "ab") as fh:
        fh.write(b'{"crc":"deadbeef","rec":{"ty')  # a torn tail
    assert summary.run(argparse.Namespace(logs=tmp_path, json=False, max_problems=50)) == 0
    text = capsys.readouterr().out
    assert "Problems: 2" in text and "truncated or corrupt tail" in text and str(log.file) in text
    assert "Episodes: 4 kept" in text
