"""End to end on real ReSkin recordings nobody here generated: import -> train -> cv.

The real indentation recordings (``shared/data/reskin_indentation_real.npz``,
board 1) are laid out as the original lab's published dataset: one class
folder per indentation depth, one episode folder per press holding a
17-column ``reskin_data.csv`` (15 B values, label, time in ns). A press's
contact rows get label depth + 1 (classes 1-3) and its rest rows are the
label-0 baseline; the rest rows also make a class-0 episode of their own
(label 1, with its first 3 rows as baseline). The expected shape, from
``shared/data/README.md``: rest always recognized, deeper presses confused,
balanced accuracy around 0.55-0.64 on one board.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from analysis import cli
from analysis.classifier import load_model

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "reskin_indentation_real.npz"
pytestmark = pytest.mark.skipif(not DATA.exists(), reason=f"real recordings not found at {DATA}")

B_COLUMNS = [c for chip in range(5) for c in (4 * chip + 1, 4 * chip + 2, 4 * chip + 3)]


def write_episode(folder: Path, b: np.ndarray, labels: np.ndarray, t0_ns: int) -> None:
    folder.mkdir(parents=True)
    t = t0_ns + np.arange(len(b), dtype=np.float64) * 2.5e6
    np.savetxt(folder / "reskin_data.csv", np.column_stack([b, labels, t]))


@pytest.fixture(scope="module")
def lab_tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("real") / "dataset"
    with np.load(DATA, allow_pickle=False) as d:
        board = d["port"] == 1
        reskin, depth, indent, contact = (d["reskin"][board], d["depth_index"][board], d["indent"][board],
                                          d["contact"][board])
    b = reskin[:, B_COLUMNS].astype(np.float64)
    t0 = 1_700_000_000 * 10**9
    for dep in (1, 2, 3):
        for ind in np.unique(indent[depth == dep]):
            press = (depth == dep) & (indent == ind)
            rest, touch = b[press & (contact == 0)], b[press & (contact == 1)]
            name = f"press_{dep}_{int(ind):02d}"
            write_episode(root / "0rest" / name, rest, np.r_[np.zeros(3), np.ones(len(rest) - 3)], t0)
            write_episode(root / f"{dep}depth" / name, np.concatenate([rest, touch]),
                          np.r_[np.zeros(len(rest)), np.full(len(touch), dep + 1.0)], t0)
            t0 += 10**9
    return root


@pytest.fixture(scope="module")
def logs(lab_tree):
    out = lab_tree.parent / "logs"
    assert cli.main(["import-cloth-reskin", str(lab_tree), "--out", str(out), "--quiet", "--json"]) == 0
    return out


def test_import_train_cv_on_real_recordings(logs, lab_tree, capsys):
    capsys.readouterr()
    model_file = lab_tree.parent / "models" / "real.skops"
    model_file.parent.mkdir(exist_ok=True)
    assert cli.main(["train", "--logs", str(logs), "--out", str(model_file), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    model = load_model(model_file)
    tr = model.metadata["training"]
    assert set(tr["episodes_per_class"]) == {"0", "1", "2", "3"}
    assert tr["episodes"] == round(0.95 * 390) and report["held_out"]["episodes"] == 390 - tr["episodes"]

    assert cli.main(["cv", "--logs", str(logs), "--folds", "8", "--json"]) == 0
    cv = json.loads(capsys.readouterr().out)
    assert cv["classes"] == [0, 1, 2, 3] and cv["readings"] == 195 * 7 + 195 * 100
    conf = np.array(cv["confusion"])
    assert conf[0, 0] > 0.97                                   # rest is always recognized
    assert max(cv["recall"]["2"], cv["recall"]["3"]) < 0.8      # deeper presses are confused ...
    assert conf[2, 1] + conf[2, 3] > 0.2 and conf[3, 1] + conf[3, 2] > 0.2   # ... with the neighbouring depths
    assert conf[1:, 0].max() < 0.1                              # ... not with rest
    assert 0.5 < cv["balanced_accuracy"]["mean"] < 0.72


def test_tare_uses_the_imported_baselines(logs, capsys):
    capsys.readouterr()
    assert cli.main(["cv", "--logs", str(logs), "--folds", "4", "--tare", "--json"]) == 0
    cv = json.loads(capsys.readouterr().out)
    assert cv["tared"] is True and cv["skipped"] == {}
    assert cv["confusion"][0][0] > 0.97       # tared rest readings sit at ~0 µT
