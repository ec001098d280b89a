"""Image vs tactile classifier on the training cloth and on cloths they never saw (the paper's finding).

    .venv/bin/python -m station.sim_episodes --logs logs/sim-images --per-label 50 --frames 4
    .venv/bin/python -m station.sim_episodes --logs logs/sim-test --cloth gray_towel white_towel patterned_cloth \\
        --per-label 15 --frames 4 --seed 7
    singulate analysis train-image --logs logs/sim-images --size 112 --epochs 10 --batch 32 --out models/image112.safetensors
    .venv/bin/python bench/image_generalization.py --train-logs logs/sim-images --test-logs logs/sim-test \\
        --model models/image112.safetensors

Both classifiers learn from the same gray-towel training episodes
(``--train-logs``): the image model is the given file (trained on them by
``train-image``), the tactile one is the paper's kNN (k = 10, distance
weights) on their tared readings, fitted here. Both are then scored on every
episode of ``--test-logs`` by cloth: balanced accuracy per frame / per reading
and per episode (the mode of its frames / readings, as a trial's window
decision), and the row-normalized per-episode confusion of the image model.
Prints markdown (docs/classifiers.md, "What the image classifier does on
unseen cloths").
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def tactile_scores(train_logs, test_logs, cloths):
    from analysis.classifier import fit_model
    from analysis.dataset import load_dataset
    from analysis.image_model import balanced_accuracy, confusion

    train = load_dataset(train_logs, cloth="gray_towel")
    model = fit_model(train.X, train.y, "knn", tare=True, baseline=train.episode_baseline[train.groups])
    out = {}
    for cloth in cloths:
        ds = load_dataset(test_logs, cloth=cloth)
        pred = np.empty(len(ds.y), np.int64)
        modes = np.empty(len(ds.episode_ids), np.int64)
        for g in range(len(ds.episode_ids)):   # each episode with its own pre-contact baseline
            rows = ds.groups == g
            pred[rows] = model.predict(ds.X[rows], baseline=ds.episode_baseline[g][None])
            modes[g] = np.bincount(pred[rows], minlength=4).argmax()
        out[cloth] = (balanced_accuracy(confusion(ds.y, pred)),
                      balanced_accuracy(confusion(ds.episode_labels, modes)), len(ds.episode_ids))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train-logs", type=Path, required=True, help="the gray-towel training episodes")
    ap.add_argument("--test-logs", type=Path, required=True, help="test episodes of every cloth")
    ap.add_argument("--model", type=Path, required=True, help="the image model trained on --train-logs")
    ap.add_argument("--cloths", nargs="+", default=["gray_towel", "white_towel", "patterned_cloth"])
    args = ap.parse_args(argv)
    from analysis.image_model import load_frames, load_image_model
    from analysis.verbs.eval_image import evaluate

    t0 = time.monotonic()
    model = load_image_model(args.model)
    tr = model.metadata.get("training", {})
    print(f"# image vs tactile, {time.strftime('%Y-%m-%d %H:%M')}, load {os.getloadavg()[0]:.2f}")
    print(f"\nimage model {args.model.name}: {model.config.size} px input (crop {model.config.crop} -> "
          f"{model.config.resize}), {tr.get('epochs')} epochs, batch {tr.get('batch')}, trained on "
          f"{len(tr.get('train_episodes', []))} episodes / {tr.get('frames')} frames "
          f"(validation balanced accuracy {model.metadata.get('val', {}).get('balanced_accuracy')})")
    tactile = tactile_scores(args.train_logs, args.test_logs, args.cloths)
    rows, confs = [], {}
    for cloth in args.cloths:
        fs = load_frames(args.test_logs, model.config, cloth=cloth)
        r = evaluate(model, fs)
        t = tactile[cloth]
        rows.append(f"| {cloth} | {r['episodes']} | {r['balanced_accuracy']:.3f} | {r['episode_balanced_accuracy']:.3f}"
                    f" | {t[0]:.3f} | {t[1]:.3f} |")
        confs[cloth] = r["episode_confusion"]
    print("\n| test cloth | episodes | image, per frame | image, per episode | tactile kNN, per reading | "
          "tactile kNN, per episode |")
    print("|---|---|---|---|---|---|")
    print("\n".join(rows))
    for cloth, conf in confs.items():
        print(f"\nImage model, per episode, {cloth} (rows true 0-3, columns predicted):\n")
        print("| true \\ pred | 0 | 1 | 2 | 3 |\n|---|---|---|---|---|")
        for c, row in enumerate(conf):
            print(f"| {c} | " + " | ".join("-" if v is None else f"{v:.2f}" for v in row) + " |")
    print(f"\n(took {time.monotonic() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
