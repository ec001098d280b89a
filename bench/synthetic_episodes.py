"""Synthetic training episodes with the structure of the paper's dataset, for benchmarks.

55 episodes, 18,838 readings (the paper's size), classes 0-3 layers. Each
reading = the board's rest baseline (board 1 of the real recordings) + the
episode's baseline drift + the class's contact pattern (scaled and perturbed
per episode, as the stack differs from grasp to grasp, ramping in as the
fingers close) + a slow drift + sensor noise (3.2 µT X/Y, 4.7 µT Z), quantized
to 0.2 µT (X/Y) and 0.3227 µT (Z). Classes 2 and 3 are close (as in Table I).
"""

from __future__ import annotations

import numpy as np

from analysis.dataset import Dataset, EpisodeData, dataset_from_episodes

REST_BOARD1 = np.array([-540, 926, 31, -439, 2736, -336, 1324, -1246, 426, 792, -55, -106, 2570, -776, -245],
                       dtype=np.float64)
# mean |dB| per chip in the real presses, depth 1: centre, top, right, bottom, left
_CHIP_SCALE = np.array([402, 140, 226, 310, 228], dtype=np.float64)
_CLASS_GAIN = np.array([1.25, 0.85, 0.55, 0.47])


def synthetic_episodes(n_episodes: int = 55, n_readings: int = 18838, seed: int = 0,
                       cloth: str = "gray_towel") -> list[EpisodeData]:
    rng = np.random.default_rng(seed)
    pattern_rng = np.random.default_rng(1234)  # the cloth's contact patterns do not depend on the seed
    dirs = pattern_rng.normal(size=(4, 5, 3))
    dirs /= np.linalg.norm(dirs, axis=2, keepdims=True)
    # classes share most of their direction (a thicker stack presses the same way, less)
    common = dirs[0]
    patterns = []
    for c in range(4):
        d = 0.8 * common + 0.2 * dirs[c]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        patterns.append((d * _CHIP_SCALE[:, None] * _CLASS_GAIN[c]).reshape(15))
    labels = np.arange(n_episodes) % 4
    rng.shuffle(labels)
    sizes = rng.integers(300, 386, size=n_episodes).astype(np.float64)
    sizes = np.floor(sizes / sizes.sum() * n_readings).astype(int)
    sizes[: n_readings - sizes.sum()] += 1
    noise_sd = np.tile([3.2, 3.2, 4.7], 5)
    quantum = np.tile([0.2, 0.2, 0.3227], 5)
    episodes = []
    for e in range(n_episodes):
        n, c = int(sizes[e]), int(labels[e])
        base = REST_BOARD1 + rng.normal(0, 20, 15)
        contact = patterns[c] * rng.normal(1.0, 0.08) + rng.normal(0, 15, 15)
        ramp = np.minimum(1.0, (np.arange(n) + 1) / max(1, int(0.1 * n)))[:, None]
        drift = np.cumsum(rng.normal(0, 0.4, (n, 15)), axis=0)
        b = base + ramp * contact + drift + rng.normal(0, noise_sd, (n, 15))
        b = np.round(b / quantum) * quantum
        rest = base + rng.normal(0, noise_sd, (20, 15))
        episodes.append(EpisodeData(key=f"synthetic/{e}", cloth=cloth, label=c,
                                    b=b.astype(np.float32), baseline=(np.round(rest / quantum) * quantum).astype(np.float32)))
    return episodes


def synthetic_dataset(n_episodes: int = 55, n_readings: int = 18838, seed: int = 0) -> Dataset:
    return dataset_from_episodes(synthetic_episodes(n_episodes, n_readings, seed))
