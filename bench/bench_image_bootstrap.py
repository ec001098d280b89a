"""The image bootstrap's budget: how good a model the operator gets, and how long it takes.

    .venv/bin/python bench/bench_image_bootstrap.py

Runs ``station.bootstrap.ensure_image_model`` (what the station's ``ctrl+o``
then ``i``, ``--headless`` and ``--study`` run) on a fresh simulated lab with
the camera (640 x 480, the default picture) for each ``--seeds`` seed, then
scores the model on fresh simulated gray-towel episodes it never saw
(``station.sim_episodes.record_episodes``, ``--test-per-label`` a label,
per frame and per episode: the mode of its frames, as the window decision).

**The lines to read** (docs/station.md, "Image classifier", "Training"):
one per seed, ``seed S: validation balanced accuracy V (E val episodes);
fresh episodes F per frame, P per episode; collect C s, train T s``, then
``median`` of those over the seeds. The bootstrap warns when V is below
``POOR_IMAGE_SCORE`` (0.8). Options: ``[--seeds 0 1 2] [--n-per-label N]
[--epochs E] [--test-per-label 8] [--out DIR]`` (``--n-per-label`` /
``--epochs`` try another budget than the bootstrap's own).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def run_seed(seed: int, out: Path, n_per_label: int, epochs: int | None, test_per_label: int) -> dict:
    from analysis.image_model import load_frames
    from analysis.verbs.eval_image import evaluate
    from station.bootstrap import bootstrap_image_config, ensure_image_model
    from station.rig_sim import SimRig
    from station.sim_episodes import record_episodes

    config = bootstrap_image_config()
    if epochs is not None:
        config = replace(config, epochs=epochs)
    marks = {"start": time.monotonic()}

    def progress(done, total, message):
        if message.startswith("training the image classifier on") and "train" not in marks:
            marks["train"] = time.monotonic()
    rig = SimRig(seed=seed, camera=True)
    try:
        model, report = ensure_image_model(rig, out / f"logs{seed}", out / f"models{seed}", progress,
                                           n_per_label=n_per_label, seed=seed, config=config,
                                           retrain=True, precision="float32")
    finally:
        rig.close()
    end = time.monotonic()
    record_episodes(out / f"test{seed}", "gray_towel", per_label=test_per_label, seed=seed + 1000,
                    frames_per_episode=10)
    result = evaluate(model, load_frames(out / f"test{seed}", model.config))
    training = model.metadata["training"]
    return {"seed": seed, "val": report.score, "val_episodes": len(training["val_episodes"]),
            "episodes": report.episodes, "frames": report.readings,
            "fresh_frame": result["balanced_accuracy"], "fresh_episode": result["episode_balanced_accuracy"],
            "collect_s": marks.get("train", end) - marks["start"], "train_s": training["seconds"],
            "poor": report.poor, "config": config}


def main(argv=None) -> int:
    from station.bootstrap import IMAGE_EPISODES_PER_LABEL

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--n-per-label", type=int, default=IMAGE_EPISODES_PER_LABEL)
    ap.add_argument("--epochs", type=int, default=None, help="default: the bootstrap's")
    ap.add_argument("--test-per-label", type=int, default=8)
    ap.add_argument("--out", type=Path, default=None, help="scratch folder (default: a temporary one)")
    args = ap.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="bench-image-bootstrap-"))
    print(f"# image bootstrap, {time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.2f}; {args.n_per_label} episodes a label; scratch {out}")
    rows = []
    for seed in args.seeds:
        r = run_seed(seed, out, args.n_per_label, args.epochs, args.test_per_label)
        c = r["config"]
        rows.append(r)
        val = "none" if r["val"] is None else f"{r['val']:.2f}"
        print(f"seed {seed}: validation balanced accuracy {val} ({r['val_episodes']} val episodes); "
              f"fresh episodes {r['fresh_frame']:.2f} per frame, {r['fresh_episode']:.2f} per episode; "
              f"collect {r['collect_s']:.0f} s, train {r['train_s']:.0f} s "
              f"({r['episodes']} episodes, {r['frames']} frames, {c.size} px, {c.epochs} epochs"
              f"{', bf16' if c.bf16 else ''}; load "
              f"{os.getloadavg()[0]:.1f}){' POOR' if r['poor'] else ''}", flush=True)

    def med(key):
        return statistics.median(r[key] if r[key] is not None else float("nan") for r in rows)
    print(f"median over {len(rows)} seeds: validation {med('val'):.2f}, fresh per frame "
          f"{med('fresh_frame'):.2f}, per episode {med('fresh_episode'):.2f}; collect {med('collect_s'):.0f} s, "
          f"train {med('train_s'):.0f} s; poor in {sum(r['poor'] for r in rows)} of {len(rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
