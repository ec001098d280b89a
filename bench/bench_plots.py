"""Plot speed: an episode of 400 readings (15 channels) in the terminal (plotext), as PNG, SVG and PDF (matplotlib).

Run: .venv/bin/python bench/bench_plots.py
"""

import tempfile
import time
from pathlib import Path

import numpy as np

from analysis import plots
from analysis.logs import Episode


def timed(f, n=3):
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t0) / n


def main() -> None:
    rng = np.random.default_rng(0)
    n = 400
    b = (np.cumsum(rng.normal(size=(n, 15)), axis=0) + np.arange(15) * 50).astype(np.float32)
    ep = Episode("s", 1, {"cloth": "gray_towel", "readings": {"b": b, "t_mono": np.arange(n) * 0.0125}}, 1, 1)
    fig = plots.episode_figure(ep)
    conf = plots.confusion_figure(rng.dirichlet(np.ones(4), size=4), [0, 1, 2, 3])
    with tempfile.TemporaryDirectory() as tmp:
        print(f"episode, terminal 100x30: {1e3 * timed(lambda: plots.to_terminal(fig, 100, 30)):.0f} ms")
        plots.save(fig, Path(tmp) / "warm.png")          # matplotlib's import and font cache, once
        print(f"episode, PNG 7 in 200 dpi: {1e3 * timed(lambda: plots.save(fig, Path(tmp) / 'e.png')):.0f} ms")
        print(f"episode, SVG:             {1e3 * timed(lambda: plots.save(fig, Path(tmp) / 'e.svg')):.0f} ms")
        print(f"episode, PDF:             {1e3 * timed(lambda: plots.save(fig, Path(tmp) / 'e.pdf')):.0f} ms")
        print(f"confusion 4x4, PNG:       {1e3 * timed(lambda: plots.save(conf, Path(tmp) / 'c.png')):.0f} ms")
        print(f"PNG size: {(Path(tmp) / 'e.png').stat().st_size / 1e3:.0f} kB")


if __name__ == "__main__":
    main()
