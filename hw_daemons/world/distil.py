"""Distil the real ReSkin indentation recordings into the world's contact patterns.

Run once, by hand (the product never reads ``../shared`` at run time)::

    .venv/bin/python -m hw_daemons.world.distil \
        ../shared/data/reskin_indentation_real.npz hw_daemons/world/contact_patterns.npz

For every board (3), probe depth (3) and location (65) it keeps the mean
contact-minus-rest change of the 15 B channels (µT), the mean normal force
(N), and each board's mean rest reading: 8.8k float32 numbers in all.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

B_COLUMNS = [i for i in range(20) if i % 4]   # drop T0..T4 from the firmware's frame order


def distil(src: Path) -> dict[str, np.ndarray]:
    """Per-press mean contact patterns from the real recordings at ``src``."""
    d = np.load(src)
    b = d["reskin"][:, B_COLUMNS].astype(np.float64)
    port, depth, indent, contact = d["port"], d["depth_index"], d["indent"], d["contact"]
    fz = -d["force"][:, 2].astype(np.float64)
    boards, depths, locs = np.unique(port), np.unique(depth), np.unique(indent)
    patterns = np.zeros((len(boards), len(depths), len(locs), 15))
    forces = np.zeros((len(boards), len(depths), len(locs)))
    rest_mean = np.zeros((len(boards), 15))
    loc_mm = np.zeros((len(locs), 2))
    for i, p in enumerate(boards):
        rests = []
        for j, dp in enumerate(depths):
            for k, ix in enumerate(locs):
                press = (port == p) & (depth == dp) & (indent == ix)
                rest, touch = press & (contact == 0), press & (contact == 1)
                if not rest.any() or not touch.any():
                    raise ValueError(f"{src}: press board={p} depth={dp} indent={ix} lacks rest or contact rows")
                patterns[i, j, k] = b[touch].mean(0) - b[rest].mean(0)
                forces[i, j, k] = fz[touch].mean()
                rests.append(b[rest].mean(0))
                loc_mm[k] = d["loc"][touch][0]
        rest_mean[i] = np.mean(rests, axis=0)
    return {"patterns_uT": patterns.astype(np.float32), "force_N": forces.astype(np.float32),
            "loc_mm": loc_mm.astype(np.float32), "rest_uT": rest_mean.astype(np.float32),
            "boards": boards.astype(np.int16), "depth_index": depths.astype(np.int16)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path, help="reskin_indentation_real.npz")
    ap.add_argument("dst", type=Path, help="output .npz (hw_daemons/world/contact_patterns.npz)")
    args = ap.parse_args(argv)
    out = distil(args.src)
    np.savez_compressed(args.dst, **out)
    print(f"wrote {args.dst}: " + ", ".join(f"{k} {v.shape}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
