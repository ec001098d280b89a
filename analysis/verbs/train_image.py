"""``singulate analysis train-image``: fit the image classifier (ResNet-18) on the logs' episode frames.

The episodes' camera frames (``analysis.frames``: beside the log, referenced
by each episode record) are cropped around the sensor and resized once, then
ResNet-18 trains with random crops and flips on the episodes not held out for
validation (by episode, ``--val-fraction`` of each class). The defaults are
the paper's (360 px crop, 224 px input, 30 epochs, batch 64, Adam 1e-3);
``--small`` is a quick configuration (64 px input, 3 epochs). Nothing is
downloaded: ``--pretrained`` takes ImageNet weights from a local file in
torchvision's format; without it the network trains from scratch.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HELP = "train the image classifier (ResNet-18) on the episodes' camera frames into models/"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cloth", help="only episodes of this cloth")
    parser.add_argument("--out", type=Path, metavar="PATH",
                        help="model file to write (default: models/image_resnet18_<cloth>_<UTC time>.safetensors)")
    parser.add_argument("--pretrained", type=Path, metavar="PATH",
                        help="ImageNet weights in torchvision's format (resnet18-f37072fd.pth), read from disk")
    parser.add_argument("--small", action="store_true",
                        help="the small configuration (64 px input, 3 epochs, batch 16) for tests and quick tries")
    parser.add_argument("--epochs", type=int, help="epochs (default 30, --small 3)")
    parser.add_argument("--batch", type=int, help="batch size (default 64, --small 16)")
    parser.add_argument("--lr", type=float, help="Adam learning rate (default 1e-3)")
    parser.add_argument("--size", type=int, metavar="PX",
                        help="network input size (default 224); the crop is resized to size x 8/7 first")
    parser.add_argument("--crop", type=int, metavar="PX", help="square around the sensor, px of the frame (default 360)")
    parser.add_argument("--centre", type=int, nargs=2, metavar=("U", "V"),
                        help="pixel of the camera's frame the crop is centred on: the sensor (default: "
                             "the frame's centre); recorded crops are read around it, refused when they "
                             "do not hold it")
    parser.add_argument("--no-flip", action="store_true", help="no random horizontal flips")
    parser.add_argument("--val-fraction", type=float, metavar="F", help="episodes of each class held out (default 0.2)")
    parser.add_argument("--every", type=int, default=1, metavar="N", help="use every N-th frame of an episode (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="seeds the split, the weights and the augmentation")
    parser.add_argument("--threads", type=int, metavar="N", help="CPU threads for torch (default 1; 2 on an idle machine)")
    parser.add_argument("--bf16", action="store_true",
                        help="mixed-precision training (bfloat16 arithmetic; ~2.6x faster at 112 px on a CPU with AMX)")
    parser.add_argument("--device", default="auto", help="auto (a GPU when present, else the CPU), cpu, cuda, cuda:1")


def default_out(cloth: str | None, when: float | None = None) -> Path:
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(when))
    return Path("models") / f"image_resnet18_{cloth or 'all'}_{stamp}.safetensors"


def config_from(args):
    from analysis.image_model import PAPER, SMALL, with_overrides

    base = SMALL if args.small else PAPER
    resize = None if args.size is None else max(args.size, round(args.size * 8 / 7))
    return with_overrides(base, epochs=args.epochs, batch=args.batch, lr=args.lr, size=args.size, resize=resize,
                          crop=args.crop, centre=None if args.centre is None else tuple(args.centre),
                          flip=False if args.no_flip else None, val_fraction=args.val_fraction,
                          seed=args.seed, threads=args.threads, bf16=True if args.bf16 else None)


def run(args) -> int:
    from analysis.frames import FramesError
    from analysis.image_model import ImageModelError, load_frames, train_image_model
    from analysis.progress import stop_on_interrupt

    if args.every < 1:
        print("train-image: --every must be >= 1", file=sys.stderr)
        return 2
    try:
        config = config_from(args)
    except ValueError as exc:
        print(f"train-image: {exc}", file=sys.stderr)
        return 2
    def say(msg):  # progress and notices go to stderr, so --json output stays one document
        print(msg, file=sys.stderr, flush=True)
    with stop_on_interrupt("train-image") as stop:
        try:
            frames = load_frames(args.logs, config, cloth=args.cloth, every=args.every)
        except FramesError as exc:
            print(f"train-image: {exc}", file=sys.stderr)
            return 1
        s = frames.summary()
        say(f"train-image: {s['frames']} frames of {s['episodes']} episodes ({', '.join(s['cloths'])}), "
            f"per class {s['episodes_per_class']}; {config.size} px input, {config.epochs} epochs")
        if args.pretrained is None:
            say("train-image: no --pretrained weights: training ResNet-18 from scratch "
                "(the paper fine-tuned ImageNet weights)")

        def progress(row):
            va = row["val_balanced_accuracy"]
            say(f"  epoch {row['epoch']:3d}  train loss {row['train_loss']:.3f}"
                + (f"  val loss {row['val_loss']:.3f}  val balanced accuracy {va:.3f}" if va is not None else "")
                + f"  ({row['seconds']:.0f} s)")
        try:
            model, report = train_image_model(frames, config, pretrained=args.pretrained, device=args.device,
                                              progress=progress)
        except (ImageModelError, ValueError) as exc:
            print(f"train-image: {exc}", file=sys.stderr)
            return 1
        va = report.val_balanced_accuracy
        say("train-image: batch-norm statistics recomputed with the final weights"
            + (f"; validation balanced accuracy {va:.3f}" if va is not None else ""))
        out = args.out or default_out(args.cloth)
        try:
            model.save(out)
        except OSError as exc:
            print(f"train-image: cannot write {out}: {exc}", file=sys.stderr)
            return 1
    if stop.interrupted:  # Ctrl-C: nothing was written
        return stop.exit_code
    result = {"model_file": str(out), "kind": model.kind, "n_parameters": model.n_parameters,
              "device": report.device, "preprocessing": model.config.preprocessing(),
              "training": model.metadata["training"], "val": model.metadata["val"],
              "problems": frames.problems}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"wrote {out}")
    print(f"  ResNet-18, {model.n_parameters:,} trainable parameters, on {report.device}; "
          f"{len(report.history)} epochs in {report.seconds:.0f} s")
    print(f"  trained on {len(report.train_episodes)} episodes, validated on {len(report.val_episodes)}")
    if report.val_balanced_accuracy is not None:
        print(f"  validation balanced accuracy {report.val_balanced_accuracy:.3f}")
    if frames.problems:
        print(f"  {len(frames.problems)} episode(s) left out; first: {frames.problems[0]}", file=sys.stderr)
    return 0
