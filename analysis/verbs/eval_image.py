"""``singulate analysis eval-image``: an image model on the logs' episodes, as ``cv`` reports a tactile one.

Every labelled episode with camera frames in ``--logs`` (``--cloth``: one
cloth's, e.g. a cloth the model never saw) is classified frame by frame; the
report is the row-normalized confusion matrix and its balanced accuracy, per
frame and per episode (the episode's decision is the mode over its frames, as
a trial's window decision is). ``--json`` output has ``classes`` and
``confusion``, so ``singulate analysis plot confusion --cv FILE`` draws it.
Episodes the model was trained on are left out (their keys are in the model file).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HELP = "an image model's confusion matrix and balanced accuracy on the logs' episodes (e.g. an unseen cloth)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", type=Path, required=True, metavar="FILE", help="image model (.safetensors)")
    parser.add_argument("--cloth", help="only episodes of this cloth")
    parser.add_argument("--every", type=int, default=1, metavar="N", help="use every N-th frame of an episode")
    parser.add_argument("--device", default="auto", help="auto (a GPU when present, else the CPU), cpu, cuda")
    parser.add_argument("--threads", type=int, metavar="N", help="CPU threads for torch (default 1)")


def evaluate(model, frames) -> dict:
    """Per-frame and per-episode (mode) confusion of ``model`` on a prepared FrameSet."""
    from analysis.image_model import balanced_accuracy, confusion

    pred = model.predict_prepared(frames.frames)
    per_frame = confusion(frames.labels, pred)
    decisions = np.array([np.bincount(pred[frames.groups == g], minlength=4).argmax()
                          for g in range(frames.n_episodes)])
    per_episode = confusion(frames.episode_labels, decisions)

    def rows(m):
        return [[None if v != v else round(float(v), 4) for v in r] for r in m]
    return {"classes": [0, 1, 2, 3], "confusion": rows(per_frame),
            "balanced_accuracy": balanced_accuracy(per_frame),
            "episode_confusion": rows(per_episode), "episode_balanced_accuracy": balanced_accuracy(per_episode),
            "frames": int(len(pred)), "episodes": frames.n_episodes, "cloths": sorted(set(frames.episode_cloths))}


def run(args) -> int:
    from analysis.frames import FramesError, FrameSet
    from analysis.image_model import ImageModelError, load_frames, load_image_model
    from analysis.progress import stop_on_interrupt

    if args.every < 1:
        print("eval-image: --every must be >= 1", file=sys.stderr)
        return 2
    with stop_on_interrupt("eval-image") as stop:
        try:
            model = load_image_model(args.model, device=args.device)
            if args.threads:
                import torch
                torch.set_num_threads(args.threads)
            fs = load_frames(args.logs, model.config, cloth=args.cloth, every=args.every)
        except (ImageModelError, FramesError, ValueError) as exc:
            print(f"eval-image: {exc}", file=sys.stderr)
            return 1
        trained = set((model.metadata.get("training") or {}).get("train_episodes") or [])
        keep = [g for g, key in enumerate(fs.episode_keys) if key not in trained]
        if len(keep) < fs.n_episodes:
            if not keep:
                print(f"eval-image: every episode in {args.logs} was used to train {args.model}", file=sys.stderr)
                return 1
            rows = np.isin(fs.groups, keep)
            remap = {g: i for i, g in enumerate(keep)}
            fs = FrameSet(fs.frames[rows], fs.labels[rows], np.array([remap[g] for g in fs.groups[rows]]),
                          [fs.episode_keys[g] for g in keep], [fs.episode_cloths[g] for g in keep],
                          fs.episode_labels[keep], fs.problems)
        result = evaluate(model, fs)
    if stop.interrupted:
        return stop.exit_code
    result.update(model=str(args.model), logs=str(args.logs), cloth_filter=args.cloth,
                  left_out_trained=int(len(trained & set(fs.episode_keys))), problems=fs.problems)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{args.model.name} on {result['episodes']} episodes, {result['frames']} frames "
          f"({', '.join(result['cloths'])}) in {args.logs}")
    for what, key in (("per frame", "confusion"), ("per episode (mode of its frames)", "episode_confusion")):
        ba = result["balanced_accuracy" if key == "confusion" else "episode_balanced_accuracy"]
        print(f"\n{what}: balanced accuracy {ba:.3f}")
        print("  true \\ pred " + " ".join(f"{c:>6}" for c in result["classes"]))
        for c, row in zip(result["classes"], result[key]):
            print(f"  {c:>11} " + " ".join("     -" if v is None else f"{v:6.3f}" for v in row))
    if fs.problems:
        print(f"{len(fs.problems)} episode(s) left out; first: {fs.problems[0]}", file=sys.stderr)
    return 0
