"""What a pinch does to the ReSkin's 15 B channels (µT, before noise and baseline).

The skin's response comes from real data: ``contact_patterns.npz`` holds the
mean contact-minus-rest change of a real ReSkin board pressed by a probe at
65 locations and three forces (≈1.8 / 4.0 / 7.2 N), distilled by
``hw_daemons.world.distil``. A pinch is modelled as such a press:

- **where**: a contact centre on the skin (where along the edge the finger
  caught the cloth: drawn per grasp) and a contact spread — bare fingers make
  a small hard contact, cloth spreads the load wider the thicker it is;
- **how hard**: the fingers close to a fixed position, so the squeezed
  thickness sets the force (``F_REF``, ``F_POWER``); the real skin saturates
  with force, as the real data do, so thick wads look alike;
- **thick wads are unreliable**: a wad of >= 9 mm sometimes seats only partly
  (the skin feels a thinner one, pressed irregularly at the pad's rim: a
  random per-grasp offset) — why three layers are the hardest class and are
  read as one or two, as in the paper's Table I;
- **a dragged edge**: two layers pinched close above the third may drag the
  third's edge in against the pad (``grasp.decide_pinch``): felt, not held —
  why two layers are sometimes read as three;
- **what cloth**: where its edge seats on the skin, a surface-texture
  signature and a shear (stiffness) term, so unseen cloths look different;
- **within a grasp**: the wad relaxes (force falls, exponentially) and the
  contact wanders slowly. The sensor's white noise, baseline, quantization
  and drift are the ReSkin simulator's job, not added here.
"""

from __future__ import annotations

import functools
import zlib
from dataclasses import dataclass
from importlib import resources

import numpy as np

from .cloth import Cloth

#: Fingertip-on-fingertip (class 0) contact: centre (mm, skin grid), spread, force (N).
FINGER_CENTRE_MM = (9.0, 7.0)
FINGER_SPREAD_MM = 1.2
FINGER_FORCE_N = 6.5
#: Where a cloth edge sits on the skin on average, and how much it moves per grasp:
#: mostly along the edge (skin y), little across it; a thicker wad sits less
#: predictably (its std grows per mm of squeezed cloth).
CLOTH_CENTRE_MM = (8.0, 8.0)
CLOTH_CENTRE_STD_MM = 0.3
CLOTH_ACROSS_STD_MM = 0.3
#: Contact spread: base + per mm of squeezed cloth.
SPREAD_BASE_MM, SPREAD_PER_MM = 1.5, 0.2
#: A thick wad often seats only partly on the skin: its lower layers are held
#: at the fingertip's rim, so the skin feels a thinner wad. Probability
#: (T - PARTIAL_FROM_MM) / PARTIAL_PER_MM, capped at PARTIAL_MAX, for a wad of
#: T mm; the skin then feels a fraction PARTIAL_FELT (uniform range) of it.
#: This is why the paper's Table I reads a quarter of 3-layer readings as
#: "1 layer": a grasp that deep, read as 1, ends a Random-Tactile trial early.
PARTIAL_FROM_MM, PARTIAL_PER_MM, PARTIAL_MAX = 9.0, 4.0, 0.7
PARTIAL_FELT = (0.1, 0.7)
#: Squeeze force for a total cloth thickness T (mm): F_REF * (T / T_REF) ** F_POWER.
#: The fingers close to a fixed position and a thicker wad stiffens as it is
#: squeezed, so force grows faster than thickness; the skin saturates instead.
#: The Delta's actuators stall at F_STALL: no wad is squeezed harder.
F_REF, T_REF, F_POWER, F_STALL = 2.6, 4.5, 1.2, 8.0
#: Texture signature fills in with squeezed thickness over this scale (mm).
T_FILL = 8.0
#: Contact centre spread grows with the felt wad's thickness (mm per mm).
CENTRE_STD_PER_MM = 0.05
#: Grasp-to-grasp firmness (lognormal sigma) for cloth and for bare fingers.
FIRMNESS_SIGMA, FINGER_FIRMNESS_SIGMA = 0.10, 0.08
#: Shear on the skin per unit stiffness and pinched layer (µT), and its grasp-to-grasp std.
#: It counts the layers the skin bears (a partly seated wad's lowest ones bend at the rim).
SHEAR_UT, SHEAR_GAIN_STD = 80.0, 0.15
#: Settling: the wad relaxes, its force falling by RELAX_PER_MM per felt mm times
#: the cloth's compliance (at most RELAX_MAX) with time constant SETTLE_TAU_S;
#: bare fingers relax by FINGER_RELAX. Slow wander: a fraction of the signal.
SETTLE_TAU_S = 0.4
RELAX_PER_MM, RELAX_MAX, FINGER_RELAX = 0.05, 0.6, 0.02
#: A wad of several layers folds unevenly and presses the chips unevenly: a
#: per-grasp random offset of UNEVEN_UT * (layers - 1) ** UNEVEN_POWER per channel.
UNEVEN_UT, UNEVEN_POWER = 1.0, 2.0
#: A wad held partly at the pad's rim presses the chips irregularly: a further
#: per-grasp random offset of this size per channel.
RIM_UNEVEN_UT = 10.0
#: A thicker wad shifts more while held: wander grows as layers ** WANDER_POWER.
WANDER_FRACTION, WANDER_POWER = 0.01, 1.5


class ContactBank:
    """Real contact patterns of one ReSkin board, interpolated in place and force.

    Parameters
    ----------
    board : int
        Which of the three recorded boards (0, 1, 2) the simulated skin is.
    """

    def __init__(self, board: int = 2):
        with resources.files(__package__).joinpath("contact_patterns.npz").open("rb") as f:
            d = np.load(f)
            self.patterns = d["patterns_uT"][board].astype(np.float64)   # (3 depths, 65 locs, 15)
            self.forces = d["force_N"][board].astype(np.float64)         # (3, 65)
            self.loc_mm = d["loc_mm"].astype(np.float64)                 # (65, 2)
        self.board = board

    def pattern(self, centre_mm, spread_mm: float, force_n: float) -> np.ndarray:
        """ΔB (15,) µT of a contact of ``force_n`` spread around ``centre_mm``.

        Linear in force below the lightest recorded press, piecewise linear
        between the three recorded forces, saturated above the hardest.
        """
        d2 = np.sum((self.loc_mm - np.asarray(centre_mm)) ** 2, axis=1)
        w = np.exp(-d2 / (2 * spread_mm ** 2))
        w /= w.sum()
        p = w @ self.patterns.transpose(1, 0, 2).reshape(len(w), -1)
        p = p.reshape(3, 15)
        f = self.forces @ w
        if force_n <= f[0]:
            return p[0] * max(force_n, 0.0) / f[0]
        if force_n >= f[2]:
            return p[2].copy()
        j = 0 if force_n < f[1] else 1
        a = (force_n - f[j]) / (f[j + 1] - f[j])
        return (1 - a) * p[j] + a * p[j + 1]


def _cloth_signature(cloth: Cloth) -> np.ndarray:
    """A fixed unit 15-vector per cloth (its texture's imprint), stable across runs."""
    return _signature(cloth.name).copy()


@functools.lru_cache(maxsize=None)
def _signature(name: str) -> np.ndarray:
    g = np.random.default_rng(zlib.crc32(name.encode()))
    v = g.normal(size=15)
    return v / np.linalg.norm(v)


#: Shear drags the skin along the slide (+x): Bx of every chip, some By.
SHEAR_DIRECTION = np.tile([1.0, 0.3, 0.0], 5)


@dataclass(frozen=True)
class GraspContact:
    """One grasp's contact on the skin: it settles from ``start_uT`` towards
    ``end_uT`` (the wad relaxing under the fingers) and wanders slowly."""

    start_uT: np.ndarray       # (15,) at the moment of closing
    end_uT: np.ndarray         # (15,) once the cloth has settled
    t_close: float             # simulated time the contact started
    wander_uT: np.ndarray      # (3, 15) amplitudes of slow sinusoids
    wander_hz: np.ndarray      # (3,)
    wander_phase: np.ndarray   # (3, 15)

    def delta(self, t: float) -> np.ndarray:
        """ΔB (15,) µT at simulated time ``t`` (a pure function of t)."""
        s = max(t - self.t_close, 0.0)
        out = self.end_uT + (self.start_uT - self.end_uT) * np.exp(-s / SETTLE_TAU_S)
        return out + np.sum(self.wander_uT * np.sin(2 * np.pi * self.wander_hz[:, None] * s
                                                     + self.wander_phase), axis=0)


class TactileModel:
    """Draws the per-grasp contact for a pinch of some layers of some cloth."""

    def __init__(self, bank: ContactBank | None = None):
        self.bank = bank or ContactBank()

    @staticmethod
    def squeeze_force(squeezed_mm: float) -> float:
        """Nominal force (N) the skin feels from a wad this thick (mm); bare fingers if 0."""
        if squeezed_mm <= 0:
            return FINGER_FORCE_N
        return min(F_REF * (squeezed_mm / T_REF) ** F_POWER, F_STALL)

    @staticmethod
    def partial_probability(squeezed_mm: float) -> float:
        """Chance that a wad this thick (mm) seats only partly on the skin."""
        return float(np.clip((squeezed_mm - PARTIAL_FROM_MM) / PARTIAL_PER_MM, 0.0, PARTIAL_MAX))

    def draw(self, cloth: Cloth, layers: int, t_close: float,
             rng: np.random.Generator, dragged: float = 0.0) -> GraspContact:
        """A new grasp's contact (a fixed number of draws from ``rng``).

        ``dragged`` is how much of one more layer (0–1) the slide dragged in
        against the pad without pinching it (see ``grasp.decide_pinch``): the
        skin feels it, the lift leaves it behind.
        """
        centre_noise = rng.normal(size=2)
        firm = rng.normal()
        tex_gain, shear_gain = rng.uniform(0.7, 1.3), rng.normal(1.0, SHEAR_GAIN_STD)
        wander_hz = rng.uniform(0.3, 2.0, 3)
        wander_phase = rng.uniform(0, 2 * np.pi, (3, 15))
        wander_mix = rng.uniform(0.3, 1.0, (3, 1))
        partial_draw, felt_fraction = rng.random(), rng.uniform(*PARTIAL_FELT)
        uneven = rng.normal(size=15)
        if layers <= 0:   # fingertip on fingertip: small, hard, repeatable contact
            centre = np.asarray(FINGER_CENTRE_MM) + 0.7 * centre_noise
            force = self.squeeze_force(0.0) * np.exp(FINGER_FIRMNESS_SIGMA * firm)
            start = self.bank.pattern(centre, FINGER_SPREAD_MM, force)
            end = self.bank.pattern(centre, FINGER_SPREAD_MM, force * (1 - FINGER_RELAX))
        else:
            wad_mm = squeezed_mm = layers * cloth.thickness_mm
            partial = partial_draw < self.partial_probability(wad_mm)
            if partial:
                squeezed_mm *= felt_fraction
            squeezed_mm += dragged * cloth.thickness_mm
            force = self.squeeze_force(squeezed_mm) * np.exp(FIRMNESS_SIGMA * firm)
            # the felt part of the wad sits like a wad that thick (a partly seated
            # wad's lower layers are held at the rim)
            centre_std = CLOTH_CENTRE_STD_MM + CENTRE_STD_PER_MM * squeezed_mm
            centre = (np.asarray(CLOTH_CENTRE_MM) + [cloth.seat_mm, 0.0]
                      + np.array([CLOTH_ACROSS_STD_MM, centre_std]) * centre_noise)
            spread = SPREAD_BASE_MM + SPREAD_PER_MM * squeezed_mm
            relax = min(RELAX_PER_MM * squeezed_mm * cloth.compliance, RELAX_MAX)
            start = self.bank.pattern(centre, spread, force)
            end = self.bank.pattern(centre, spread, force * (1 - relax))
            fill = 1.0 - np.exp(-squeezed_mm / T_FILL)
            cloth_terms = tex_gain * cloth.texture_uT * fill * _cloth_signature(cloth)
            shear_layers = squeezed_mm / cloth.thickness_mm   # the layers the skin bears
            cloth_terms = cloth_terms + shear_gain * SHEAR_UT * cloth.stiffness * shear_layers * SHEAR_DIRECTION
            fold_uT = UNEVEN_UT * max(layers - 1, 0) ** UNEVEN_POWER + (RIM_UNEVEN_UT if partial else 0.0)
            cloth_terms = cloth_terms + fold_uT * uneven
            start, end = start + cloth_terms, end + cloth_terms
        felt_layers = 1.0 if layers <= 0 else squeezed_mm / cloth.thickness_mm
        wander = WANDER_FRACTION * felt_layers ** WANDER_POWER * (np.abs(start) + 20.0) * wander_mix
        return GraspContact(start_uT=start, end_uT=end, t_close=t_close, wander_uT=wander,
                            wander_hz=wander_hz, wander_phase=wander_phase)
