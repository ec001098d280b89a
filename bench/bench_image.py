"""The image classifier's speed: a window decision, frame by frame, and training per epoch.

    .venv/bin/python bench/bench_image.py

**The target line** is the one starting ``WindowDecider (every frame)``: the
median latency from a window's last frame to the decision over every frame of
the window must be <= 50 ms on the CPU at the paper's 224 px (issue 12). By
default it runs what the station runs by default: precision ``auto`` (bf16
where the CPU computes it natively), one torch thread. Options:
``[--precision auto|float32|bf16] [--size 224] [--windows 10] [--train-frames 64]
[--threads 1] [--device auto] [--model FILE]``.

Prints (docs/benchmarks.md, "Image classifier"), for a ResNet-18 of the given
input size (224 = the paper's) on 640 x 480 simulated frames:

1. one frame through the model (crop, resize, network), batches of 1 and 4, ms per frame;
2. ``decide`` on a whole window of 22 frames (0.45 s at 50 frames/s) after it closed;
3. ``WindowDecider``: the window's frames fed as a camera delivers them (one
   every 20 ms), classified on a worker thread while the window is open; the
   latency from the window's last frame to the decision over every frame of
   the window (median and max over ``--windows`` windows) and how many frames
   were still waiting when the window closed;
4. training: one pass of ``--train-frames`` frames (batch 32, random crops and
   flips, Adam), ms per frame, and the epoch time this means for the
   simulated training set (``--set-frames``, default 800 = 200 episodes x 4).

Runs torch with ``--threads`` (1 by default: the lab's machines are shared).
Without ``--model`` the weights are untrained (the same speed as trained ones)
and bf16 is not checked against float32 (an untrained network has no classes
worth comparing); with ``--model`` the model is loaded as the station loads it,
the check included, and the header says what the check found.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from analysis.image_model import PAPER, PRECISIONS, ImageModel, network_input, resnet18_4  # noqa: E402
from hw_daemons.camera.render import CameraState, Renderer  # noqa: E402
from hw_daemons.world import ManualClock, World  # noqa: E402

WINDOW_FRAMES, FRAME_PERIOD_S = 22, 0.02


def sim_frames(n: int, seed: int = 0) -> np.ndarray:
    world = World(seed=seed, clock=ManualClock())
    x0, y0, z0 = world.start
    for x, z in ((x0, z0), (x0, 0.235), (x0 + 0.04, 0.235), (x0 + 0.04, 0.255)):
        world.set_ee_position(x, y0, z)
    world.set_gripper_closed(True)
    r, rng = Renderer(640, 480, seed=seed), np.random.default_rng(seed)
    state = CameraState.from_world(world)
    return np.stack([r.render(state, rng) for _ in range(n)])


def med(ts) -> float:
    return 1000 * statistics.median(ts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=224, help="network input px (default 224, the paper's)")
    ap.add_argument("--windows", type=int, default=10, help="windows timed (default 10)")
    ap.add_argument("--train-frames", type=int, default=64, help="frames in the timed training pass")
    ap.add_argument("--set-frames", type=int, default=800, help="frames of the training set an epoch covers")
    ap.add_argument("--device", default="auto", help="auto (a GPU when present), cpu, cuda")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    ap.add_argument("--precision", choices=PRECISIONS, default="auto",
                    help="auto (the station's default: bf16 where native), float32, bf16")
    ap.add_argument("--model", type=Path, help="a trained model file (default: untrained weights, same speed)")
    ap.add_argument("--agree-logs", type=Path,
                    help="with --model: how often bf16 and float32 predictions agree on these logs' frames")
    args = ap.parse_args(argv)
    import torch

    frames = sim_frames(WINDOW_FRAMES)
    if args.model is not None:
        from analysis.image_model import load_image_model

        model = load_image_model(args.model, device=args.device, precision=args.precision)
        cfg = model.config
        if args.agree_logs is not None:
            from analysis.image_model import load_frames

            fs = load_frames(args.agree_logs, cfg)
            exact = load_image_model(args.model, device=args.device)
            same = float(np.mean(model.predict_prepared(fs.frames) == exact.predict_prepared(fs.frames)))
            print(f"{model.precision} and float32 predictions agree on {100 * same:.2f} % of "
                  f"{len(fs.labels)} frames")
    else:
        cfg = replace(PAPER, size=args.size, resize=max(args.size, round(args.size * 8 / 7)), threads=args.threads)
        model = ImageModel(resnet18_4(), cfg, device=args.device)
        # untrained: its own float32 logits on these frames stand in for a file's check frames
        prepared = model.prepare(frames[:4])
        model.check = (prepared, model._predict_logits(model.net, prepared))
        model.use_precision(args.precision, source="the untrained network")
    torch.set_num_threads(args.threads)
    print(f"# bench_image  {time.strftime('%Y-%m-%d %H:%M')}  load {os.getloadavg()[0]:.2f}  "
          f"device {model.device}  input {cfg.size} px (crop {cfg.crop} -> {cfg.resize})  "
          f"{model.precision_note}  {args.threads} thread(s)  torch {torch.__version__}")
    model.predict(frames[:4])  # warm up

    for b in (1, 4):
        ts = []
        for _ in range(max(3, args.windows)):
            t = time.perf_counter()
            model.predict(frames[:b], batch=b)
            ts.append((time.perf_counter() - t) / b)
        print(f"one frame (batch {b}):                 {med(ts):8.1f} ms per frame")

    ts = []
    for _ in range(max(3, args.windows // 2)):
        t = time.perf_counter()
        model.decide(frames)
        ts.append(time.perf_counter() - t)
    print(f"decide({WINDOW_FRAMES} frames) after the window:  {med(ts):8.1f} ms")

    lat, left = [], []
    for _ in range(args.windows):
        w = model.window(max_batch=4)
        t_next = time.perf_counter()
        for f in frames:
            t_next += FRAME_PERIOD_S
            time.sleep(max(0.0, t_next - time.perf_counter()))
            w.add(f)
        t_end = time.perf_counter()
        left.append(len(w._pending))
        w.decide(timeout=60)
        lat.append(time.perf_counter() - t_end)
    print(f"WindowDecider (every frame), a frame every {1000 * FRAME_PERIOD_S:.0f} ms: window end -> "
          f"decision median {med(lat):.1f} ms, max {1000 * max(lat):.1f} ms; waiting at the end: "
          f"median {statistics.median(left):.0f} frames")

    x = model.prepare(sim_frames(min(args.train_frames, 16)))
    x = np.concatenate([x] * int(np.ceil(args.train_frames / len(x))))[:args.train_frames]
    y = torch.randint(0, 4, (len(x),))
    opt = torch.optim.Adam(model.net.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(0)
    model.net.train()
    t = time.perf_counter()
    for i in range(0, len(x), 32):
        inp = network_input(x[i:i + 32], cfg, model.device, train=True, generator=gen)
        loss = torch.nn.functional.cross_entropy(model.net(inp), y[i:i + 32].to(model.device))
        opt.zero_grad()
        loss.backward()
        opt.step()
    per = (time.perf_counter() - t) / len(x)
    print(f"training: {1000 * per:.1f} ms per frame -> {per * args.set_frames / 60:.1f} min per epoch of "
          f"{args.set_frames} frames")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
