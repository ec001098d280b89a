"""The simulator's figures: pinch statistics and the paper's tactile-kNN study.

Drives ``hw_daemons.world.World`` in-process with a ``ManualClock``:

1. pinch statistics from many seeded grasps: P(layers pinched | height) per
   cloth, two-layer difficulty, slip rates, open-loop success at the lab's
   hand-tuned heights (0.237 m for 1 layer, 0.235 m for 2);
2. training episodes on the gray towel with the paper's protocol (approach
   height uniform within ±2 mm of each label's nominal height, close, ~1 s at
   400 Hz, label = layers actually pinched), then StandardScaler + kNN (k=10)
   on single 15-D readings, episode-grouped random 80/20 splits, row-normalized
   confusion matrices averaged over folds;
3. the gray-towel classifier tested on the unseen cloths.

Usage::

    .venv/bin/python bench/sim_classifier_study.py --seeds 0 1 2 --grasps 300 --out /tmp/study.md

Readings come from the ReSkin simulator (``hw_daemons.reskin.sim.SimulatedSkin``,
board 1: real rest baseline, white noise, quantization, drift) with
``world.tactile_delta()`` as its contact, read in chunks of 10 readings (25 ms).
Each episode and each feedback attempt is tared by default (minus the mean of
its 0.1 s before the close), as the station's classifier is: the skin's slow
baseline drift (tens of µT over minutes) is larger than what tells two
layers from three. ``--raw`` keeps the un-tared readings of the paper's pipeline.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import numpy as np
from sklearn.model_selection import GroupShuffleSplit
from sklearn.neighbors import KNeighborsClassifier
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from hw_daemons.reskin.sim import SimulatedSkin
from hw_daemons.world import CLOTHS, ManualClock, World, get_cloth
from hw_daemons.world.stack import Stack, TABLE_Z, nominal_layer_thickness

RATE_HZ = 400.0
CHUNK = 10                   # readings per skin read (25 ms; the contact changes slowly)
B_COLUMNS = [i for i in range(20) if i % 4]   # Bx, By, Bz of chips 0-4 in the firmware's frame
D_SLIDE, D_LIFT, FINAL_LIFT = 0.04, 0.02, 0.04
OPEN_LOOP = {1: 0.237, 2: 0.235}
BASELINE_N = 40              # readings of the pre-contact baseline a tared reading subtracts


def nominal_heights(cloth: str = "gray_towel", n_layers: int = 4) -> dict[int, float]:
    """Each label's nominal approach height (m): the middle of its band in the nominal stack.

    Label 0 is 4 mm above the first boundary (well clear of the top layer);
    label 3 is the middle between the third boundary and the table.
    """
    c = get_cloth(cloth)
    b = Stack(c, tuple(nominal_layer_thickness(c, n_layers))).boundaries()
    b = [float(v) for v in b]
    return {0: round(b[0] + 0.004, 4), 1: round((b[0] + b[1]) / 2, 4),
            2: round((b[1] + b[2]) / 2, 4), 3: round((b[2] + TABLE_Z) / 2, 4)}


def grasp(world: World, height: float, n_readings: int = 0, final_lift: bool = False,
          skin: SimulatedSkin | None = None, tare: bool = False):
    """One grasp with the paper's motion: down, slide, lift, close [, readings] [, final lift], open.

    Returns (ground truth after the grasp, readings (n_readings, 15) µT of
    ``skin``, or the bare tactile deltas when there is no skin). ``tare``
    subtracts the mean of the skin's 0.1 s just before the close, as the
    station's classifier does.
    """
    x0, y0, z0 = world.start
    world.set_ee_position(x0, y0, z0)
    world.set_ee_position(x0, y0, height)
    world.set_ee_position(x0 + D_SLIDE, y0, height)
    world.set_ee_position(x0 + D_SLIDE, y0, height + D_LIFT)
    baseline = _baseline(world, skin) if tare and skin is not None else 0.0
    world.set_gripper_closed(True)
    deltas = np.empty((n_readings, 15))
    if skin is not None:
        skin.skip_to_now()
    for i in range(0, n_readings, CHUNK):
        m = min(CHUNK, n_readings - i)
        world.clock.advance(m / RATE_HZ)
        deltas[i:i + m] = (world.tactile_delta() if skin is None
                           else skin.read(m).readings[:, B_COLUMNS])
    if final_lift:
        world.set_ee_position(x0 + D_SLIDE, y0, height + D_LIFT + FINAL_LIFT)
    truth = world.ground_truth()
    world.set_gripper_closed(False)
    world.set_ee_position(x0, y0, z0)
    return truth, deltas - baseline


def _baseline(world: World, skin: SimulatedSkin) -> np.ndarray:
    """Mean of the skin's readings over the 0.1 s before the fingers close."""
    skin.skip_to_now()
    world.clock.advance(BASELINE_N / RATE_HZ)
    return skin.read(BASELINE_N).readings[:, B_COLUMNS].mean(axis=0)


# -- 1. pinch statistics ----------------------------------------------------------
def pinch_table(seed: int, heights, n: int = 1000) -> dict[str, np.ndarray]:
    """P(layers pinched = k | height) per cloth, the stack re-laid before every grasp."""
    out = {}
    for cloth in CLOTHS:
        world = World(seed=seed, cloth=cloth, clock=ManualClock())
        p = np.zeros((len(heights), 4))
        for i, h in enumerate(heights):
            for _ in range(n):
                world.reset_stack()
                p[i, grasp(world, h)[0]["layers_pinched"]] += 1
        out[cloth] = p / n
    return out


def lift_stats(seed: int, n: int = 2000) -> dict[str, dict]:
    """Open-loop success at the lab's heights, slip rates by layers pinched, crumples."""
    out = {}
    for cloth in CLOTHS:
        world = World(seed=seed, cloth=cloth, clock=ManualClock())
        s = {"open_loop": {}, "slip": {}}
        slips = {1: [0, 0], 2: [0, 0], 3: [0, 0]}
        for k, h in OPEN_LOOP.items():
            ok = 0
            for _ in range(n):
                world.reset_stack()
                t = grasp(world, h, final_lift=True)[0]
                ok += t["layers_held"] == k
                if t["layers_pinched"] in slips:
                    slips[t["layers_pinched"]][0] += t["slipped"]
                    slips[t["layers_pinched"]][1] += 1
            s["open_loop"][k] = ok / n
        for k in slips:   # fill the 3-layer row from deep grasps
            h = nominal_heights(cloth)[k]
            for _ in range(n // 2):
                world.reset_stack()
                t = grasp(world, h, final_lift=True)[0]
                if t["layers_pinched"] == k:
                    slips[k][0] += t["slipped"]
                    slips[k][1] += 1
            s["slip"][k] = slips[k][0] / max(slips[k][1], 1)
        out[cloth] = s
    return out


# -- 2./3. the tactile classifier -------------------------------------------------------
@dataclass
class Episodes:
    X: np.ndarray        # (n_readings, 15)
    y: np.ndarray        # label of each reading
    group: np.ndarray    # episode index of each reading
    labels: np.ndarray   # label per episode


def collect(seed: int, cloth: str, per_label: int, n_readings: int = 380,
            stride: int = 1, heights: dict | None = None, tare: bool = False) -> Episodes:
    """Training-style episodes: for each label, per_label grasps at nominal ± 2 mm (``tare``: see ``grasp``)."""
    world = World(seed=seed, cloth=cloth, clock=ManualClock())
    skin = SimulatedSkin(seed=seed, board=1, contact=world.tactile_delta, clock=world.clock)
    rng = np.random.default_rng([seed, 11])
    heights = heights or nominal_heights("gray_towel")
    X, y, g, labels = [], [], [], []
    plan = [k for k in heights for _ in range(per_label)]
    rng.shuffle(plan)
    for e, k in enumerate(plan):
        world.reset_stack()
        h = heights[k] + rng.uniform(-0.002, 0.002)
        truth, r = grasp(world, h, n_readings, skin=skin, tare=tare)
        label = truth["layers_pinched"]
        world.clock.advance(4.0)   # release, re-stack: ~5 s an episode
        r = r[::stride]
        X.append(r)
        y.append(np.full(len(r), label))
        g.append(np.full(len(r), e))
        labels.append(label)
    return Episodes(np.concatenate(X), np.concatenate(y), np.concatenate(g), np.array(labels))


def knn():
    return make_pipeline(StandardScaler(), KNeighborsClassifier(n_neighbors=10))


def confusion(y_true, y_pred, k=4) -> np.ndarray:
    m = np.zeros((k, k))
    np.add.at(m, (y_true, y_pred), 1)
    rows = m.sum(1, keepdims=True)
    return np.divide(m, rows, out=np.full_like(m, np.nan), where=rows > 0)


def cross_validate(ep: Episodes, folds: int, seed: int):
    """Mean row-normalized confusion and balanced accuracy (mean, std) over grouped 80/20 splits."""
    split = GroupShuffleSplit(n_splits=folds, test_size=0.2, random_state=seed)
    cms, bas = [], []
    for tr, te in split.split(ep.X, ep.y, ep.group):
        pred = knn().fit(ep.X[tr], ep.y[tr]).predict(ep.X[te])
        cm = confusion(ep.y[te], pred)
        cms.append(cm)
        bas.append(np.nanmean(np.diag(cm)))
    return np.nanmean(cms, axis=0), float(np.mean(bas)), float(np.std(bas))


def transfer(train: Episodes, test: Episodes):
    pred = knn().fit(train.X, train.y).predict(test.X)
    cm = confusion(test.y, pred)
    return cm, float(np.nanmean(np.diag(cm)))


# -- 4. the feedback policy on the simulated world ----------------------------------------
def feedback_trials(seed: int, cloth: str, k: int, model, n_trials: int = 100,
                    start: float = 0.239, step: float = 0.002, max_attempts: int = 10,
                    n_readings: int = 160, tare: bool = True):
    """Feedback-Tactile: start at 0.239, 2 mm deeper/shallower by the mode of the
    classifier's predictions, lift 4 cm when it says k. Returns (success rate,
    attempts mean, attempts std, prediction failures, grasp failures)."""
    world = World(seed=seed, cloth=cloth, clock=ManualClock())
    skin = SimulatedSkin(seed=seed, board=1, contact=world.tactile_delta, clock=world.clock)
    ok = pred_fail = grasp_fail = 0
    attempts = []
    for _ in range(n_trials):
        world.reset_stack()
        h = start
        for n in range(1, max_attempts + 1):
            x0, y0, z0 = world.start
            truth, r = grasp_and_hold(world, h, n_readings, skin, tare)
            decision = int(np.bincount(model.predict(r), minlength=4).argmax())
            if decision == k:
                world.set_ee_position(x0 + D_SLIDE, y0, h + D_LIFT + FINAL_LIFT)
                t = world.ground_truth()
                world.set_gripper_closed(False)
                world.set_ee_position(x0, y0, z0)
                if t["layers_held"] == k:
                    ok += 1
                elif t["layers_pinched"] == k:
                    grasp_fail += 1      # slipped out during the lift
                else:
                    pred_fail += 1       # premature: the classifier said k wrongly
                break
            world.set_gripper_closed(False)
            world.set_ee_position(x0, y0, z0)
            h += -step if decision < k else step
        else:
            pred_fail += 1               # exhausted
        attempts.append(n)
    return ok / n_trials, float(np.mean(attempts)), float(np.std(attempts)), pred_fail, grasp_fail


def grasp_and_hold(world: World, height: float, n_readings: int, skin: SimulatedSkin,
                   tare: bool = True):
    """Down, slide, lift, close and read; the gripper stays closed."""
    x0, y0, z0 = world.start
    world.set_ee_position(x0, y0, z0)
    world.set_ee_position(x0, y0, height)
    world.set_ee_position(x0 + D_SLIDE, y0, height)
    world.set_ee_position(x0 + D_SLIDE, y0, height + D_LIFT)
    baseline = _baseline(world, skin) if tare else 0.0
    world.set_gripper_closed(True)
    skin.skip_to_now()
    world.clock.advance(n_readings / RATE_HZ)
    r = skin.read(n_readings).readings[:, B_COLUMNS]
    return world.ground_truth(), r - baseline


# -- report -----------------------------------------------------------------------------
def md_matrix(cm: np.ndarray) -> str:
    lines = ["| true \\ pred | 0 | 1 | 2 | 3 |", "|---|---|---|---|---|"]
    for i, row in enumerate(cm):
        lines.append(f"| {i} | " + " | ".join("—" if np.isnan(v) else f"{v:.3f}" for v in row) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--per-label", type=int, default=50, help="gray-towel training episodes per label")
    ap.add_argument("--test-per-label", type=int, default=25, help="unseen-cloth episodes per label")
    ap.add_argument("--folds", type=int, default=100)
    ap.add_argument("--stride", type=int, default=4,
                    help="keep every n-th reading of an episode for the kNN (4: ~95 per episode)")
    ap.add_argument("--grasps", type=int, default=1000, help="grasps per height for the pinch table")
    ap.add_argument("--skip-stats", action="store_true")
    ap.add_argument("--feedback-trials", type=int, default=100,
                    help="Feedback-Tactile trials per cloth and k with each seed's classifier (0: skip)")
    ap.add_argument("--raw", action="store_true",
                    help="un-tared readings, as the paper's pipeline (default: each episode and attempt "
                         "minus its 0.1 s pre-contact baseline, as the station's classifier)")
    ap.add_argument("--out", help="also write the markdown report here")
    a = ap.parse_args(argv)
    tare = not a.raw
    t0 = time.time()
    out = [f"Nominal label heights (gray towel, m): {nominal_heights()}", ""]

    def say(s=""):
        out.append(s)
        print(s, flush=True)

    say(out[0])
    say()
    if not a.skip_stats:
        heights = np.round(np.arange(0.245, 0.2255, -0.001), 4)
        tables = pinch_table(a.seeds[0], heights, a.grasps)
        for cloth, p in tables.items():
            say(f"### P(layers pinched | height), {cloth} (seed {a.seeds[0]}, {a.grasps} grasps a height, stack re-laid each)")
            say()
            say("| height (m) | 0 | 1 | 2 | 3 |")
            say("|---|---|---|---|---|")
            for h, row in zip(heights, p):
                say(f"| {h:.3f} | " + " | ".join(f"{v:.2f}" for v in row) + " |")
            say()
            say(f"Best P(1) = {p[:, 1].max():.2f} at {heights[p[:, 1].argmax()]:.3f}; "
                f"best P(2) = {p[:, 2].max():.2f} at {heights[p[:, 2].argmax()]:.3f}")
            say()
        say("### Open-loop success (exactly k held after the 4 cm lift) and slip rates")
        say()
        say("| seed | cloth | 1 layer @0.237 | 2 layers @0.235 | slip, 1 pinched | slip, 2 | slip, 3 |")
        say("|---|---|---|---|---|---|---|")
        for seed in a.seeds:
            for cloth, s in lift_stats(seed).items():
                say(f"| {seed} | {cloth} | {s['open_loop'][1]:.2f} | {s['open_loop'][2]:.2f} | "
                    f"{s['slip'][1]:.3f} | {s['slip'][2]:.3f} | {s['slip'][3]:.3f} |")
        say()

    for seed in a.seeds:
        gray = collect(seed, "gray_towel", a.per_label, stride=a.stride, tare=tare)
        counts = np.bincount(gray.labels, minlength=4)
        cm, ba, sd = cross_validate(gray, a.folds, seed)
        say(f"### Seed {seed}: gray towel, {len(gray.labels)} episodes (labels 0-3: {counts.tolist()}), "
            f"{len(gray.y)} readings, {a.folds} folds")
        say()
        say(md_matrix(cm))
        say()
        say(f"Balanced accuracy {ba:.3f} ± {sd:.3f}")
        say()
        if a.feedback_trials:
            model = knn().fit(gray.X, gray.y)
            say(f"Feedback-Tactile with this classifier ({a.feedback_trials} trials each, "
                f"start 0.239, step 2 mm, at most 10 attempts):")
            say()
            say("| cloth | k | success | attempts | prediction failures | grasp failures |")
            say("|---|---|---|---|---|---|")
            for cloth in CLOTHS:
                for k in (1, 2):
                    sr, am, asd, pf, gf = feedback_trials(seed + 2000, cloth, k, model, a.feedback_trials,
                                                          tare=tare)
                    say(f"| {cloth} | {k} | {sr:.2f} | {am:.1f} ± {asd:.1f} | {pf} | {gf} |")
            say()
        for cloth in CLOTHS:
            if cloth == "gray_towel":
                continue
            test = collect(seed + 1000, cloth, a.test_per_label, stride=a.stride, tare=tare)
            tcm, tba = transfer(gray, test)
            say(f"Trained on gray towel, tested on {cloth} ({len(test.labels)} episodes): "
                f"balanced accuracy {tba:.3f}")
            say()
            say(md_matrix(tcm))
            say()
    say(f"(took {time.time() - t0:.0f} s)")
    if a.out:
        with open(a.out, "w") as f:
            f.write("\n".join(out) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
