"""The paper's cloths and the properties the simulated world needs of them.

Numbers are millimetres, probabilities or dimensionless gains. They were
calibrated (``bench/paper_comparison.py``, ``bench/sim_classifier_study.py``,
``docs/simulator.md``) so that the simulated lab reproduces the paper's
Tables I-III: the gray towel its open-loop, random and feedback results and
its classifier; the unseen cloths differ in thickness, compliance,
slipperiness, stiffness and surface texture, as the paper describes them.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Cloth:
    """One cloth type, as it behaves in a folded stack and between the fingers.

    Parameters
    ----------
    name : str
        Lab name (``gray_towel``, ``white_towel``, ``patterned_cloth``).
    thickness_mm : float
        Thickness of one folded layer, uncompressed (3–5 mm).
    compliance : float
        Fraction of the top layer's thickness the sliding fingertip presses
        away (0–1); deeper layers are pressed less (see ``stack.py``).
    press_mm : float
        How far the top layer, lifted by the finger, presses the second layer
        down onto the third: the 2/3 capture boundary rises by this much (the
        paper's two-layer difficulty).
    edge_waviness_mm : float
        Std of the edge height along the stack's edge: where along the edge
        the finger enters changes the effective height from grasp to grasp.
    crumple : float
        Probability that, when the finger reaches under two or more layers,
        the lowest of them crumples back and is not pinched.
    slip : float
        Probability that one pinched layer slips out during the final lift.
    slip_growth : float
        Factor on the slip probability per extra pinched layer.
    stiffness : float
        Bending stiffness (0–1): more stiffness, more shear on the skin.
    texture_uT : float
        Size of the cloth's surface-texture signature on the skin (µT).
    seat_mm : float
        Where the cloth's edge seats on the skin, across the edge, relative to
        the gray towel (mm): thicker or stiffer cloth sits further out.
    ride_mm : float
        How far below the middle of the top layer the fingertip must enter to
        get under it: a soft top layer's edge, free above, bends down under
        the tilted fingertip and rides over it (the 0/1 boundary falls by this
        much; see ``stack.py``).
    shut_mm : float
        How much further the gap under the second layer shuts each time a grasp
        of two or more layers lets go (the released second layer falls back
        onto the third): later attempts of a trial catch two layers less often.
    """

    name: str
    thickness_mm: float
    compliance: float
    press_mm: float
    edge_waviness_mm: float
    crumple: float
    slip: float
    slip_growth: float
    stiffness: float
    texture_uT: float
    seat_mm: float = 0.0
    shut_mm: float = 0.0
    ride_mm: float = 0.0


GRAY_TOWEL = Cloth("gray_towel", thickness_mm=4.5, compliance=0.8, press_mm=1.8,
                   edge_waviness_mm=0.5, crumple=0.05, slip=0.05, slip_growth=2.0,
                   stiffness=0.35, texture_uT=25.0, shut_mm=1.0, ride_mm=0.2)
WHITE_TOWEL = Cloth("white_towel", thickness_mm=5.0, compliance=0.62, press_mm=1.2,
                    edge_waviness_mm=1.3, crumple=0.08, slip=0.12, slip_growth=3.0,
                    stiffness=0.25, texture_uT=50.0, seat_mm=0.5, shut_mm=0.6)
PATTERNED_CLOTH = Cloth("patterned_cloth", thickness_mm=3.5, compliance=0.30, press_mm=0.4,
                        edge_waviness_mm=1.0, crumple=0.12, slip=0.14, slip_growth=5.0,
                        stiffness=0.6, texture_uT=50.0, seat_mm=-1.0)

#: The cloths by lab name; gray towel is the training cloth.
CLOTHS: dict[str, Cloth] = {c.name: c for c in (GRAY_TOWEL, WHITE_TOWEL, PATTERNED_CLOTH)}


def get_cloth(name: str) -> Cloth:
    """The cloth called ``name``; a clear error lists the known ones."""
    try:
        return CLOTHS[name]
    except KeyError:
        raise ValueError(f"unknown cloth {name!r}; known cloths: {', '.join(CLOTHS)}") from None
