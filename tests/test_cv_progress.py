"""Progress lines on stderr and the clean Ctrl-C stop shared by the analysis verbs."""

from __future__ import annotations

import io

from analysis.progress import EXIT_INTERRUPTED, Progress, stop_on_interrupt


def test_progress_on_a_pipe_prints_counted_lines_and_can_be_silenced():
    out = io.StringIO()
    with Progress(total=3, what="folds", label="cv", stream=out, every_s=0.0) as p:
        for _ in range(3):
            p.advance()
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("cv: 1/3 folds") and lines[-1].startswith("cv: 3/3 folds")
    quiet = io.StringIO()
    Progress(total=3, stream=quiet, enabled=False).advance()
    assert quiet.getvalue() == ""


def test_ctrl_c_ends_the_block_with_one_line_and_exit_130():
    err = io.StringIO()
    with stop_on_interrupt("train", stream=err) as stop:
        raise KeyboardInterrupt
    assert stop.interrupted and stop.exit_code == EXIT_INTERRUPTED == 130
    assert err.getvalue() == "train: interrupted by Ctrl-C, stopped; nothing was written\n"
    with stop_on_interrupt("train", stream=err) as ok:
        pass
    assert ok.exit_code == 0


def test_time_left_leaves_out_the_first_step(monkeypatch):
    # the first fold pays one-off costs (compiling the kNN search): the estimate uses the later rate
    clock = iter([0.0, 10.0, 11.0, 12.0])
    monkeypatch.setattr("analysis.progress.time.monotonic", lambda: next(clock))
    out = io.StringIO()
    p = Progress(total=12, what="folds", label="cv", stream=out, every_s=0.0)
    for _ in range(3):
        p.advance()
    lines = out.getvalue().splitlines()
    assert lines[0] == "cv: 1/12 folds (10.0 s)"
    assert lines[1] == "cv: 2/12 folds (11.0 s, ~10 s left)"
    assert lines[2] == "cv: 3/12 folds (12.0 s, ~9 s left)"
