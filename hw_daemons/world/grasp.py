"""What a grasp pinches, and what slips out during the final lift.

Pure functions of the stack, the cloth and a random generator (the world's
grasp-outcome stream), so the statistics can be studied without a World.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cloth import Cloth
from .stack import Stack

#: Std (m) of each boundary's own jitter, on top of the edge waviness; the
#: k-th boundary jitters k times as much (deeper edges are pressed and less defined).
BOUNDARY_JITTER = 0.0001
#: Of a multi-layer slip, the chance that all layers go (else only the lowest).
SLIP_ALL = 0.25
#: A fingertip that slides in under two layers close above the third (the gap
#: there is pressed nearly shut) drags the third layer's edge in against the
#: pad: with probability DRAG_MAX at the 2/3 boundary, falling linearly to 0
#: DRAG_ZONE_M above it. The edge is felt (DRAG_FELT of a layer) but not
#: pinched: the lift leaves it behind. Why two layers sometimes read as three.
DRAG_MAX, DRAG_ZONE_M, DRAG_FELT = 1.0, 0.0007, (0.7, 1.0)


@dataclass(frozen=True)
class Pinch:
    """The outcome of closing the fingers after a slide at ``entry_z``."""

    layers: int
    entry_z: float
    effective_z: float
    crumpled: bool
    dragged: float = 0.0     # how much of the next layer's edge was dragged in (felt, not held)


def decide_pinch(stack: Stack, entry_z: float | None, rng: np.random.Generator) -> Pinch:
    """Layers between the fingers when they close.

    Parameters
    ----------
    stack : Stack
    entry_z : float or None
        Fingertip z when it crossed the stack's edge; ``None`` if it never
        slid in (the fingers then close on nothing: 0 layers).
    rng : numpy.random.Generator
        Always consumes the same number of draws, so later grasps stay
        reproducible whatever this one did.

    Notes
    -----
    Where along the edge the finger enters moves the effective height by the
    cloth's edge waviness; each boundary also jitters a little. If the finger
    reaches under two or more layers, the lowest may crumple back. Under two
    layers close above the third, it may drag the third's edge in (felt only).
    """
    cloth = stack.cloth
    wave, crumple_draw = rng.normal(0.0, cloth.edge_waviness_mm * 1e-3), rng.random()
    jitter = rng.normal(0.0, BOUNDARY_JITTER, stack.max_pinch) * np.arange(1, stack.max_pinch + 1)
    drag_draw, drag_felt = rng.random(), rng.uniform(*DRAG_FELT)
    if entry_z is None:
        return Pinch(0, float("nan"), float("nan"), False)
    z = entry_z + wave
    z_floor = stack.top_z - sum(stack.layer_thickness_m)   # the table: fingertip rides on it
    b = np.sort(stack.boundaries() + jitter)[::-1]
    layers = int(np.sum(b > max(z, z_floor)))
    crumpled = layers >= 2 and crumple_draw < cloth.crumple
    if crumpled:
        layers -= 1
    dragged = 0.0
    if layers == 2 and not crumpled and len(b) > 2:
        p_drag = DRAG_MAX * max(0.0, 1.0 - (z - b[2]) / DRAG_ZONE_M)
        dragged = drag_felt if drag_draw < p_drag else 0.0
    return Pinch(layers, float(entry_z), float(z), bool(crumpled), float(dragged))


def slip_probability(cloth: Cloth, layers: int) -> float:
    """Chance that a pinch of ``layers`` loses a layer during the final lift."""
    if layers <= 0:
        return 0.0
    return min(1.0, cloth.slip * cloth.slip_growth ** (layers - 1))


def decide_slip(cloth: Cloth, layers: int, rng: np.random.Generator) -> int:
    """Layers still held after the final lift (two draws, always)."""
    slip_draw, all_draw = rng.random(), rng.random()
    if slip_draw >= slip_probability(cloth, layers):
        return layers
    return 0 if (layers == 1 or all_draw < SLIP_ALL) else layers - 1
