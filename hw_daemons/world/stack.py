"""The folded cloth stack on the table, and where a fingertip catches its layers.

Geometry, all absolute z in metres (the frame of the ``[heights]`` config):

- the table is at ``TABLE_Z``; the stack's ``n`` layers lie on it, layer 1 on top;
- the sliding fingertip presses the top layers: layer k keeps
  ``t * (1 - compliance * PRESS_DECAY**(k-1))`` of its thickness ``t``;
- a fingertip sliding in at height h enters the nearest gap: above the top
  (0 layers) or below layer k (k layers). The capture boundary between
  "k-1" and "k" layers is therefore half-way through layer k, except that a
  soft top layer's free edge bends down under the tilted fingertip, which
  must enter the cloth's ``ride_mm`` deeper to get under it;
- the lifted top layer presses the second one down onto the third and shuts
  the gap below it: a fingertip aimed near that gap no longer finds it and
  slides under the third layer too, so the boundary between "2" and "3"
  rises by the cloth's ``press_mm``. That is why two layers are harder than
  one (the paper's Fig. 4);
- each grasp of two or more layers that lets go leaves the second layer
  fallen back onto the third: the gap shuts a little more (``shut_mm``, see
  ``Stack.released``) until the operator re-lays the stack, so the later
  attempts of a trial catch two layers less often;
- the bottom layer lies flat on the table and has no gap below it, so at most
  ``n - 1`` layers can be pinched.

For the gray towel (4 layers) the nominal boundaries are about 0.2373,
0.2358, 0.2346 m: the lab's open-loop heights 0.237 / 0.235 / 0.228 sit in
the 1 / 2 / 3 layer bands, and the feedback start 0.239 is above the stack.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .cloth import Cloth

#: Table surface z (m). Same for every cloth: the lab's table does not move.
TABLE_Z = 0.2272
#: How fast the fingertip's compression fades with depth in the stack.
PRESS_DECAY = 0.55
#: The operator lays the stack top within this range (m) of its nominal height.
MAX_HEIGHT_VARIATION = 0.0015
#: Per-layer thickness jitter (fraction), before fitting to the drawn top height.
LAYER_JITTER = 0.08
#: However shut the gap under the second layer, a fingertip between the 1/2 and
#: 2/3 boundaries still catches two layers over at least this band (m).
MIN_TWO_BAND = 0.0002


def nominal_layer_thickness(cloth: Cloth, n_layers: int) -> np.ndarray:
    """Pressed thickness (m) of each layer, top first, without jitter."""
    k = np.arange(n_layers)
    return cloth.thickness_mm * 1e-3 * (1.0 - cloth.compliance * PRESS_DECAY ** k)


def nominal_top(cloth: Cloth, n_layers: int) -> float:
    """Top-of-stack z (m) of a stack laid exactly as designed."""
    return TABLE_Z + float(nominal_layer_thickness(cloth, n_layers).sum())


@dataclass(frozen=True)
class Stack:
    """One laying of the stack (immutable; ``reset_stack`` makes a new one).

    Parameters
    ----------
    cloth : Cloth
    layer_thickness_m : tuple of float
        Pressed thickness of each layer, top layer first.
    """

    cloth: Cloth
    layer_thickness_m: tuple[float, ...]
    gap_shut_m: float = 0.0

    def released(self) -> "Stack":
        """The stack after a grasp of two or more layers let go: the second layer,
        fallen back onto the third, shuts the gap under it by the cloth's ``shut_mm``."""
        return replace(self, gap_shut_m=self.gap_shut_m + self.cloth.shut_mm * 1e-3)

    @property
    def n_layers(self) -> int:
        return len(self.layer_thickness_m)

    @property
    def top_z(self) -> float:
        """z (m) of the top of the stack."""
        return TABLE_Z + float(sum(self.layer_thickness_m))

    @property
    def max_pinch(self) -> int:
        """Most layers a finger can get under (the bottom one lies flat)."""
        return self.n_layers - 1

    def boundaries(self) -> np.ndarray:
        """Capture boundaries (m), descending: below ``b[k-1]`` >= k layers are caught."""
        t = np.asarray(self.layer_thickness_m)
        above = np.concatenate([[0.0], np.cumsum(t)[:-1]])   # cloth above layer k
        b = self.top_z - above - t / 2
        # a soft top layer's free edge bends down under the fingertip: it must
        # enter a little deeper to get under it
        b[0] -= self.cloth.ride_mm * 1e-3
        # the lifted top layer presses the second down onto the third and
        # shuts the gap under it: aimed near it, the fingertip slides under the
        # third too (and more so once released grasps have shut it further)
        if len(b) > 2:
            b[2] = min(b[2] + self.cloth.press_mm * 1e-3 + self.gap_shut_m, b[1] - MIN_TWO_BAND)
        return b[: self.max_pinch]

    def layers_below(self, z: float) -> int:
        """Layers caught by a fingertip entering at exactly ``z`` (no uncertainty)."""
        return int(np.sum(self.boundaries() > z))

    def describe(self) -> dict:
        """Plain-data summary for ``World.ground_truth()``."""
        return {
            "n_layers": self.n_layers,
            "table_z": TABLE_Z,
            "top_z": round(float(self.top_z), 6),
            "layer_thickness_m": [round(float(t), 6) for t in self.layer_thickness_m],
            "boundaries_m": [round(float(b), 6) for b in self.boundaries()],
            "gap_shut_m": round(float(self.gap_shut_m), 6),
        }


def lay_stack(cloth: Cloth, n_layers: int, rng: np.random.Generator) -> Stack:
    """Lay a stack as an operator would: top within ±0.75 mm of nominal, layers jittered.

    The top height is drawn uniformly within ``MAX_HEIGHT_VARIATION`` (total
    range 1.5 mm); each layer's thickness is jittered by up to
    ±``LAYER_JITTER`` and the layers are then scaled to fill the drawn height.
    """
    if n_layers < 3:
        raise ValueError(f"a stack needs >= 3 layers, got n_layers={n_layers}")
    t = nominal_layer_thickness(cloth, n_layers)
    top = nominal_top(cloth, n_layers) + rng.uniform(-0.5, 0.5) * MAX_HEIGHT_VARIATION
    t = t * rng.uniform(1 - LAYER_JITTER, 1 + LAYER_JITTER, n_layers)
    t = t * (top - TABLE_Z) / t.sum()
    return Stack(cloth=cloth, layer_thickness_m=tuple(float(x) for x in t))
