"""import-cloth-reskin: CSV parse speed (ours vs np.loadtxt) and a whole import, on real ReSkin values.

Builds a tree in the original lab's layout from ../shared/data/reskin_indentation_real.npz.
Run: .venv/bin/python bench/bench_import.py [--episodes 40] [--rows 500]
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from analysis.importer import import_cloth_reskin, parse_reskin_csv

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "reskin_indentation_real.npz"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--rows", type=int, default=500)
    a = ap.parse_args()
    frames = np.load(DATA)["reskin"]
    b_cols = [c for c in range(20) if c % 4 != 0]  # drop the 5 temperatures
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "dataset"
        for e in range(a.episodes):
            layers = e % 4
            rows = frames[e * a.rows:(e + 1) * a.rows][:, b_cols].astype(np.float64)
            labels = np.where(np.arange(a.rows) < a.rows // 10, 0, layers + 1)
            t = 1.6e18 + np.arange(a.rows) * 1e7
            folder = root / f"{layers}cloth-openloop" / f"ep{e:03d}"
            folder.mkdir(parents=True)
            np.savetxt(folder / "reskin_data.csv", np.column_stack([rows, labels, t]))
        one = next(root.rglob("reskin_data.csv"))
        t0 = time.perf_counter()
        for _ in range(5):
            parse_reskin_csv(one)
        ours = (time.perf_counter() - t0) / 5
        t0 = time.perf_counter()
        for _ in range(5):
            np.loadtxt(one)
        loadtxt = (time.perf_counter() - t0) / 5
        print(f"one CSV of {a.rows} rows x 17: parse_reskin_csv {1e3 * ours:.1f} ms, np.loadtxt {1e3 * loadtxt:.1f} ms")
        t0 = time.perf_counter()
        report = import_cloth_reskin(root, Path(tmp) / "logs")
        dt = time.perf_counter() - t0
        print(f"import of {report.episodes} episodes, {report.readings + report.baseline_readings} rows: "
              f"{dt:.2f} s ({(report.readings + report.baseline_readings) / dt:.0f} rows/s)")


if __name__ == "__main__":
    main()
