"""Simulated training episodes with camera frames, for the image (and tactile) classifiers.

Runs the paper's training protocol in the in-process simulated lab
(``station.rig_sim.SimRig``: the world, arm, gripper and ReSkin on one manual
clock) with a simulated webcam (``hw_daemons.camera.sim.SimulatedCamera``)
looking on: per episode the stack is re-laid, the approach height drawn
uniformly within ±2 mm of the label's nominal height (``[heights]``), the
fingers slide in, lift and close, and for one second the skin is read and the
camera films. Each episode is written as the station writes one (an
``episode`` record with its readings and pre-contact baseline), labelled with
the layers the world says were pinched, plus its frames beside the log
(``analysis.frames``: ``<session>/frames/<name>.npz``, referenced by the
record's ``frames``). One session per cloth.

    .venv/bin/python -m station.sim_episodes --logs logs/sim-images --cloth gray_towel --per-label 40

When the station records frames with its own episodes, ``singulate analysis
train-image`` reads those the same way.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from station.policies import Heights
from station.rig_sim import SimRig

EPISODE_S = 1.0      # readings and frames while closed (the station's training episode)
BASELINE_S = 0.1     # pre-contact readings, for tare


def record_episodes(logs_dir: str | Path, cloth: str = "gray_towel", per_label: int = 40, seed: int = 0,
                    frames_per_episode: int = 8, width: int = 640, height: int = 480, fps: float = 50.0,
                    config=None, progress=None) -> Path:
    """Record ``per_label`` episodes for each of 0-3 intended layers; returns the session folder.

    ``frames_per_episode`` frames are kept of the ~50 the camera takes in the
    episode's second, evenly spaced (the grasp is still: neighbouring frames
    differ by sensor noise). ``progress(done, total)`` after each episode.
    """
    from analysis.frames import write_frames
    from analysis.logs import SessionLog
    from hw_daemons.camera.sim import SimulatedCamera

    heights = Heights.from_config(config)
    rig = SimRig(seed=seed, cloth=cloth, config=config)
    cam = SimulatedCamera(rig.world, seed=seed, width=width, height=height, fps=fps, clock=rig.clock)
    rng = np.random.default_rng([seed, 0xE915])
    order = rng.permutation(np.repeat(np.arange(4), per_label))
    log = SessionLog.create(logs_dir, cloth=cloth, operator="sim_episodes",
                            config={"sim_episodes": {"seed": seed, "per_label": per_label,
                                                     "frames_per_episode": frames_per_episode,
                                                     "camera": [width, height, fps]}})
    try:
        for i, intended in enumerate(order):
            h = round(heights.nominal(int(intended)) + rng.uniform(-heights.episode_jitter, heights.episode_jitter), 6)
            rig.set_cloth(cloth)
            rig.open_gripper()
            rig.start_pose()
            rig.move(0.0, 0.0, h - rig.start_z())
            rig.move(heights.d_slide, 0.0, 0.0)
            rig.move(0.0, 0.0, heights.d_lift)
            baseline = rig.baseline(BASELINE_S)
            rig.close_gripper()
            cam.skip_to_now()
            readings = rig.record(EPISODE_S)
            # the grasp is still while it is recorded, so the window's frames can be drawn now
            due = cam.due()
            keep = set(np.linspace(0, due - 1, min(frames_per_episode, due)).round().astype(int).tolist())
            frames, times = [], []
            for j in range(due):
                if j in keep:
                    b = cam.read(1)
                    frames.append(b.frames[0])
                    times.append(b.t[0])
                else:
                    cam.skip(1)
            truth = rig.ground_truth()
            rig.open_gripper()
            rig.start_pose()
            ref = write_frames(log.path, np.stack(frames), np.asarray(times))
            log.append({"type": "episode", "cloth": cloth, "intended_layers": int(intended), "height_m": h,
                        "label": int(truth["layers_pinched"]), "readings": readings.as_record(),
                        "baseline": baseline.as_record(), "t_close": readings.t_start, "t_open": readings.t_end,
                        "gaps": readings.gaps, "frames": ref,
                        "sim_truth": {k: truth[k] for k in ("layers_pinched", "layers_held", "crumpled",
                                                            "entry_height_m")}})
            if progress is not None:
                progress(i + 1, len(order))
    finally:
        log.close()
    return log.path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m station.sim_episodes", description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=Path, required=True, metavar="DIR", help="log folder to write the sessions into")
    ap.add_argument("--cloth", nargs="+", default=["gray_towel"], help="one session per cloth (default gray_towel)")
    ap.add_argument("--per-label", type=int, default=40, metavar="N", help="episodes per intended label 0-3 (default 40)")
    ap.add_argument("--frames", type=int, default=8, metavar="N", help="frames kept per episode (default 8)")
    ap.add_argument("--seed", type=int, default=0, help="seeds the world, the camera and the heights (default 0)")
    ap.add_argument("--size", type=int, nargs=2, default=[640, 480], metavar=("W", "H"), help="frame size (default 640 480)")
    args = ap.parse_args(argv)
    if args.per_label < 1 or args.frames < 1:
        print("sim_episodes: --per-label and --frames must be >= 1", file=sys.stderr)
        return 2
    for i, cloth in enumerate(args.cloth):
        t0 = time.monotonic()

        def progress(done, total, cloth=cloth):
            print(f"\r{cloth}: {done}/{total} episodes", end="", file=sys.stderr, flush=True)
        try:
            path = record_episodes(args.logs, cloth, args.per_label, args.seed + 1000 * i, args.frames,
                                   *args.size, progress=progress)
        except ValueError as exc:
            print(f"\nsim_episodes: {exc}", file=sys.stderr)
            return 2
        print(f"\n{cloth}: {4 * args.per_label} episodes in {path} ({time.monotonic() - t0:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
