"""Import the original lab's published ReSkin dataset into a session log.

Layout (see ``../shared/reference/protocol-and-parameters.md``)::

    DIR/<class folder>/<episode folder>/reskin_data.csv

Class folders start with the number of layers (``0cloth_norub_auto_robot``,
``1cloth-openloop``, ...). Each ``reskin_data.csv`` is numpy ``savetxt``
output: space separated, 17 columns: 15 B values (Bx, By, Bz of chips 0–4),
a label (0 = no contact, 1–4 = 0–3 layers pinched) and the ROS time in ns.

One session for the whole import, one ``episode`` record per episode folder:
rows with label 1–4 are the grasp ``readings`` (number of layers = label − 1),
label-0 rows are the episode's ``baseline``. Temperatures are absent: ``temp``
is all NaN. ``t_mono`` and ``t_wall`` are both the ROS time in seconds.
``reskin_data_cmd.csv`` (a shorter copy in the published set) is ignored.
"""

from __future__ import annotations

import io
import math
import re
import signal
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from analysis.logs import Problem, SessionLog

__all__ = ["N_COLUMNS", "CSV_NAME", "ImportReport", "parse_reskin_csv", "find_episodes", "import_cloth_reskin"]

N_COLUMNS = 17
CSV_NAME = "reskin_data.csv"
SOURCE = "cloth-reskin"


@dataclass
class ImportReport:
    """What an import did.

    Attributes
    ----------
    session_id, path : str, Path
        The session written (None if nothing was found to import).
    episodes, readings, baseline_readings : int
        Imported counts.
    skipped_episodes : int
        Episode folders not imported (see ``problems``).
    skipped_rows : int
        Bad rows left out of otherwise imported episodes.
    problems : list of Problem
        Each with file and line (or None for whole-file problems).
    interrupted : bool
        Ctrl-C stopped it; what was written is valid.
    """

    session_id: str | None = None
    path: Path | None = None
    found: int = 0
    episodes: int = 0
    readings: int = 0
    baseline_readings: int = 0
    skipped_episodes: int = 0
    skipped_rows: int = 0
    by_label: dict = field(default_factory=dict)
    problems: list[Problem] = field(default_factory=list)
    interrupted: bool = False

    def to_dict(self) -> dict:
        return {
            "session_id": self.session_id,
            "path": None if self.path is None else str(self.path),
            "found": self.found,
            "episodes": self.episodes,
            "readings": self.readings,
            "baseline_readings": self.baseline_readings,
            "skipped_episodes": self.skipped_episodes,
            "skipped_rows": self.skipped_rows,
            "by_label": {str(k): v for k, v in sorted(self.by_label.items())},
            "interrupted": self.interrupted,
            "problems": [p.to_dict() for p in self.problems],
        }


def _line_problem(file: str, line: int, message: str) -> Problem:
    return Problem(file, line, message, kind="line")


def parse_reskin_csv(path: str | Path) -> tuple[np.ndarray, list[Problem]]:
    """Parse one ``reskin_data.csv`` into an (n, 17) float64 array.

    Rows with the wrong number of columns, non-numeric or non-finite values are left out
    and reported (file, 1-based line); every good row is kept. Blank lines are
    ignored.

    Fast path: numpy's C parser (``np.loadtxt``, fast since numpy 1.23) on
    the whole file; only if that fails is the file checked line by line to
    find and report the bad rows.
    """
    path = Path(path)
    file = str(path)
    text = path.read_bytes().decode("utf-8", errors="replace")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data" for empty files
            data = np.loadtxt(io.StringIO(text), dtype=np.float64, ndmin=2, comments=None)
        if data.shape[1] == N_COLUMNS and np.isfinite(data).all():
            return data, []
        if data.size == 0:
            return np.empty((0, N_COLUMNS)), []
    except ValueError:
        pass
    return _parse_checking_lines(text, file)


def _parse_checking_lines(text: str, file: str) -> tuple[np.ndarray, list[Problem]]:
    """The slow path: find rows with a wrong column count, a non-number or NaN/inf; keep the rest."""
    problems: list[Problem] = []
    rows = []
    for i, line in enumerate(text.split("\n")):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) != N_COLUMNS:
            problems.append(_line_problem(file, i + 1, f"{len(tokens)} columns, expected {N_COLUMNS} (row skipped)"))
            continue
        try:
            values = [float(tok) for tok in tokens]
        except ValueError:
            bad = next(tok for tok in tokens if not _is_float(tok))
            problems.append(_line_problem(file, i + 1, f"non-numeric value {bad[:30]!r} (row skipped)"))
            continue
        if not all(math.isfinite(v) for v in values):
            bad = next(tok for tok, v in zip(tokens, values) if not math.isfinite(v))
            problems.append(_line_problem(file, i + 1, f"non-finite value {bad[:30]!r} (row skipped)"))
            continue
        rows.append(values)
    return np.array(rows, dtype=np.float64).reshape(-1, N_COLUMNS), problems


def _is_float(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _natural_key(path: Path) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(path))]


def find_episodes(root: str | Path) -> list[Path]:
    """Every ``reskin_data.csv`` under ``root``, in natural order (class folder, then episode)."""
    return sorted(Path(root).rglob(CSV_NAME), key=_natural_key)


def _class_layers(rel: Path) -> int | None:
    m = re.match(r"(\d+)", rel.parts[0]) if len(rel.parts) > 1 else None
    return int(m.group(1)) if m else None


def _episode_record(csv_path: Path, root: Path, data: np.ndarray, cloth: str,
                    report: ImportReport) -> dict | None:
    """Build the episode record, or None (with a problem) if there is nothing to import."""
    file = str(csv_path)
    rel = csv_path.parent.relative_to(root)
    folder_layers = _class_layers(csv_path.relative_to(root))
    labels = data[:, 15]
    valid = np.isin(labels, (0, 1, 2, 3, 4))
    if not valid.all():
        bad = np.flatnonzero(~valid)
        report.problems.append(Problem(file, None, f"{bad.size} row(s) with labels outside 0-4 "
                                       f"(e.g. {labels[bad[0]]!r}) skipped"))
        report.skipped_rows += int(bad.size)
    grasp = valid & (labels > 0)
    if not grasp.any():
        report.problems.append(Problem(file, None, "empty episode: no grasp readings (label 1-4); skipped"))
        return None
    values, n_per = np.unique(labels[grasp], return_counts=True)
    episode_label = int(values[np.argmax(n_per)])
    if values.size > 1:
        other = grasp & (labels != episode_label)
        report.problems.append(Problem(file, None, f"mixed grasp labels {values.astype(int).tolist()}; "
                                       f"kept the {int(n_per.max())} rows of label {episode_label}, "
                                       f"skipped {int(other.sum())}"))
        report.skipped_rows += int(other.sum())
        grasp &= labels == episode_label
    layers = episode_label - 1
    if folder_layers is not None and folder_layers != layers:
        report.problems.append(Problem(file, None, f"class folder says {folder_layers} layers but the rows say "
                                       f"{layers} (label {episode_label}); the rows' label is used"))
    base = valid & (labels == 0)

    def block(mask: np.ndarray) -> dict:
        t = data[mask, 16] / 1e9
        n = int(mask.sum())
        return {
            "b": data[mask, :15].astype(np.float32),
            "temp": np.full((n, 5), np.nan, np.float32),
            "t_mono": t,
            "t_wall": t.copy(),
        }

    readings = block(grasp)
    return {
        "type": "episode",
        "cloth": cloth,
        "intended_layers": folder_layers,
        "height_m": None,
        "label": layers,
        "readings": readings,
        "baseline": block(base),
        "t_close": float(readings["t_mono"][0]),
        "t_open": float(readings["t_mono"][-1]),
        "source": str(rel),
    }


def import_cloth_reskin(
    src: str | Path,
    logs_dir: str | Path,
    *,
    cloth: str = "gray_towel",
    operator: str = "import",
    progress: Callable[[int, int, ImportReport], None] | None = None,
) -> ImportReport:
    """Convert the original lab's dataset under ``src`` into one new session in ``logs_dir``.

    Parameters
    ----------
    src : path
        The dataset root (holding the class folders).
    logs_dir : path
        Where the session folder is created.
    cloth : str
        Cloth name for every episode (the published set was recorded on one cloth).
    progress : callable(done, total, report), optional
        Called after each episode folder.

    Returns
    -------
    ImportReport
        Ctrl-C stops the import between episodes: ``interrupted`` is set and
        every episode already written stays valid (each record is durable).

    Raises
    ------
    FileNotFoundError
        If ``src`` is not a folder.
    """
    root = Path(src)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such dataset folder")
    report = ImportReport()
    csvs = find_episodes(root)
    report.found = len(csvs)
    if not csvs:
        report.problems.append(Problem(str(root), None, f"no {CSV_NAME} found under this folder"))
        return report
    log = SessionLog.create(logs_dir, cloth=cloth, operator=operator,
                            config={"importer": SOURCE, "source_dir": str(root.resolve())}, source=SOURCE)
    report.session_id, report.path = log.session_id, log.path
    stop = _StopOnCtrlC()
    try:
        for i, csv_path in enumerate(csvs):
            if stop.requested:
                report.interrupted = True
                break
            try:
                data, problems = parse_reskin_csv(csv_path)
            except OSError as exc:
                report.problems.append(Problem(str(csv_path), None, f"cannot read: {exc}; skipped"))
                report.skipped_episodes += 1
                continue
            report.problems.extend(problems)
            report.skipped_rows += len(problems)
            record = _episode_record(csv_path, root, data, cloth, report)
            if record is None:
                report.skipped_episodes += 1
            else:
                log.append(record)
                report.episodes += 1
                report.readings += record["readings"]["b"].shape[0]
                report.baseline_readings += record["baseline"]["b"].shape[0]
                report.by_label[record["label"]] = report.by_label.get(record["label"], 0) + 1
            if progress is not None:
                progress(i + 1, len(csvs), report)
    except KeyboardInterrupt:
        report.interrupted = True
    finally:
        stop.restore()
        log.close()
    return report


class _StopOnCtrlC:
    """While importing, Ctrl-C asks to stop after the current episode instead of raising mid-write."""

    def __init__(self):
        self.requested = False
        self._old = None
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)

    def _handle(self, signum, frame):
        if self.requested:  # a second Ctrl-C: the user means it
            raise KeyboardInterrupt
        self.requested = True

    def restore(self) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            self._old = None


class ProgressPrinter:
    """Progress on a terminal: one rewritten line at most every 0.2 s (plain lines if not a tty)."""

    def __init__(self, stream, every_s: float = 0.2):
        self.stream = stream
        self.every_s = every_s
        self._last = 0.0
        self._tty = hasattr(stream, "isatty") and stream.isatty()

    def __call__(self, done: int, total: int, report: ImportReport) -> None:
        now = time.monotonic()
        if done < total and now - self._last < (self.every_s if self._tty else 5.0):
            return
        self._last = now
        msg = f"imported {report.episodes} episodes ({done}/{total} folders, {report.readings} readings)"
        if self._tty:
            self.stream.write("\r" + msg + ("\n" if done == total else ""))
        else:
            self.stream.write(msg + "\n")
        self.stream.flush()
