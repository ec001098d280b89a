"""Plots: terminal figures and the files --save writes (PNG read back, SVG parsed, PDF fonts)."""

import argparse
import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from analysis import plots
from analysis.logs import SessionLog, read_logs
from analysis.verbs import plot as plot_verb


def _png(path):
    """The saved PNG as an (h, w, 4) float image (matplotlib reads it back)."""
    from matplotlib import image

    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return image.imread(path)


def _svg_texts(path):
    root = ET.fromstring(path.read_text())
    return [t.text or "".join(t.itertext()) for t in root.iter("{http://www.w3.org/2000/svg}text")]


def _log_with_episode_and_trials(tmp_path):
    rng = np.random.default_rng(1)
    n = 120
    b = (rng.normal(size=(n, 15)) * 5 + np.arange(15) * 100).astype(np.float32)
    with SessionLog.create(tmp_path, cloth="gray_towel", operator="o") as log:
        eid = log.append({"type": "episode", "cloth": "gray_towel", "label": 2,
                          "readings": {"b": b, "t_mono": np.arange(n) * 0.01}})
        for i, (method, ok) in enumerate([("Feedback-Tactile", True)] * 4 + [("Fixed-Open-Loop", False)] * 2
                                         + [("Fixed-Open-Loop", True)] * 2):
            log.append({"type": "trial_start", "trial": f"t{i}", "method": method, "cloth": "gray_towel",
                        "target_k": 1})
            log.append({"type": "outcome", "trial": f"t{i}", "outcome": "success" if ok else "grasp_failure",
                        "failure_type": None if ok else "slipped", "attempts": 1})
    return log, eid


def _args(tmp_path, what, **kw):
    base = dict(logs=tmp_path, json=False, what=what, save=None, width=100, height=30)
    base.update(kw)
    return argparse.Namespace(**base)


def test_plot_episode_in_terminal_and_as_png(tmp_path, capsys):
    log, eid = _log_with_episode_and_trials(tmp_path)
    out = tmp_path / "ep.png"
    args = _args(tmp_path, "episode", episode=f"{log.session_id}/{eid}", baseline=False, save=out)
    assert plot_verb.run(args) == 0
    text = capsys.readouterr().out
    assert f"episode {log.session_id}/{eid}" in text and "120 readings" in text
    img = _png(out)
    assert img.shape[1] > 1000 and img.shape[0] > 600          # 7 in wide at 200 dpi, three panels
    mfig = plots.to_matplotlib(plots.episode_figure(read_logs(tmp_path).episode(f"{log.session_id}/{eid}")))
    axes = mfig.get_axes()
    assert [ax.get_ylabel() for ax in axes] == ["Bx (µT)", "By (µT)", "Bz (µT)"]     # a real µ, lower case
    assert all(len(ax.get_lines()) == 5 for ax in axes)                               # one line per chip
    # By bare id works when unambiguous; a missing one is a clear error.
    assert plot_verb.run(_args(tmp_path, "episode", episode=str(eid), baseline=False)) == 0
    capsys.readouterr()
    assert plot_verb.run(_args(tmp_path, "episode", episode="77", baseline=False)) == 1
    assert "no episode '77'" in capsys.readouterr().err


def test_plot_success_svg_and_json(tmp_path, capsys):
    _log_with_episode_and_trials(tmp_path)
    out = tmp_path / "s.svg"
    assert plot_verb.run(_args(tmp_path, "success", cloth=None, k=None, save=out, json=True)) == 0
    data = json.loads(capsys.readouterr().out)
    rates = {r["method"]: (r["successes"], r["n"]) for r in data["rows"]}
    assert rates == {"Feedback-Tactile": (4, 4), "Fixed-Open-Loop": (2, 4)}
    texts = _svg_texts(out)
    assert "4/4" in texts and "2/4" in texts and "Fixed-Open-Loop" in texts        # text stays text
    pdf = tmp_path / "s.pdf"
    assert plot_verb.run(_args(tmp_path, "success", cloth=None, k=None, save=pdf)) == 0
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF") and b"STIX" in data                              # the serif font, embedded


def test_plot_confusion_from_cv_json(tmp_path, capsys):
    cv = tmp_path / "cv.json"
    cv.write_text(json.dumps({"model": "knn", "classes": [0, 1, 2, 3],
                              "confusion": [[1, 0, 0, 0], [0, 0.75, 0.25, 0], [0, 0.5, 0.5, 0], [0, 0, 0, None]],
                              "balanced_accuracy": {"mean": 0.75, "std": 0.1}}))
    txt = tmp_path / "c.txt"
    assert plot_verb.run(_args(tmp_path, "confusion", cv=cv, model=None, save=txt)) == 0
    text = capsys.readouterr().out
    assert "75%" in text and "balanced accuracy 0.75" in text and "predicted layers" in text
    assert txt.read_text() == text
    png = tmp_path / "c.png"
    assert plot_verb.run(_args(tmp_path, "confusion", cv=cv, model=None, save=png)) == 0
    img = _png(png)
    dark = (img[..., :3].max(axis=2) < 0.35).sum()          # Blues at 1.0 is a dark navy
    assert dark > 1000                                       # the full diagonal cells
    bad = tmp_path / "bad.json"
    bad.write_text('{"classes": [0, 1]}')
    assert plot_verb.run(_args(tmp_path, "confusion", cv=bad, model=None)) == 1
    assert "no 'confusion'" in capsys.readouterr().err


def test_unsupported_suffix_names_the_supported_ones(tmp_path):
    fig = plots.confusion_figure(np.eye(2), [0, 1])
    with pytest.raises(ValueError, match=r"\.png, \.svg, \.pdf, \.txt, \.html"):
        plots.save(fig, tmp_path / "x.jpg")


def test_terminal_figures_do_not_leak_into_each_other():
    line = plots.LineFigure("first", [plots.Panel("a", [("s", np.arange(5.0), np.arange(5.0))]),
                                      plots.Panel("b", [("s", np.arange(5.0), -np.arange(5.0))])])
    bars = plots.BarFigure("second", ["m1", "m2"], ["g"], [[0.5, 1.0]])
    plots.to_terminal(line, 80, 20)
    text = plots.to_terminal(bars, 80, 15)
    assert "second" in text and "first" not in text


def test_plot_confusion_from_a_model_evaluates_it_on_the_logs(tmp_path, capsys):
    from analysis.classifier import fit_model

    rng = np.random.default_rng(3)
    with SessionLog.create(tmp_path / "logs", cloth="gray_towel", operator="o") as log:
        for label in (0, 1, 2, 3) * 2:
            log.append({"type": "episode", "cloth": "gray_towel", "label": label,
                        "readings": {"b": rng.normal(100 * label, 1, size=(20, 15)).astype(np.float32)}})
    X = np.vstack([rng.normal(100 * k, 1, size=(30, 15)) for k in range(4)]).astype(np.float32)
    y = np.repeat(np.arange(4), 30)
    model_file = fit_model(X, y).save(tmp_path / "m.skops")
    args = _args(tmp_path / "logs", "confusion", cv=None, model=model_file, json=True)
    assert plot_verb.run(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 8 and out["counts"] == (np.eye(4, dtype=int) * 40).tolist()


def test_plot_episode_takes_the_number_the_station_shows(tmp_path, capsys):
    log, eid = _log_with_episode_and_trials(tmp_path)
    for key in ("#1", f"{log.session_id}/#1"):
        assert plot_verb.run(_args(tmp_path, "episode", episode=key, baseline=False)) == 0
        assert f"episode {log.session_id}/{eid}" in capsys.readouterr().out
    assert plot_verb.run(_args(tmp_path, "episode", episode="#7", baseline=False)) != 0
    assert "#7" in capsys.readouterr().err
