"""Kinematics of the two-finger mini-Delta: fingertip positions <-> actuator strokes.

Each finger is a linear delta: three vertical linear actuators on a circle of
radius 1 cm carry 6 cm links that meet at the fingertip. For an actuator at
``(ax, ay)`` with stroke ``s`` (cm), the fingertip ``(x, y, z)`` satisfies::

    (x - ax)^2 + (y - ay)^2 + (z + z_offset - s)^2 = link^2

so the inverse is closed-form, ``s = z + z_offset - sqrt(link^2 - d^2)``; the
forward map is the intersection of three spheres (trilateration).

Units: fingertips in centimetres (as the lab's code and configs), strokes in
metres (as the firmware takes them). The first finger's actuators sit at
180 deg, +60 deg, -60 deg; the second finger's are the same rotated by 180 deg
(0 deg, -120 deg, +120 deg), as in the original host code.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .protocol import STROKE_MAX_M, STROKE_MIN_M

FIRST_FINGER_ANGLES_DEG = (180.0, 60.0, -60.0)
SECOND_FINGER_ANGLES_DEG = (0.0, -120.0, 120.0)


class KinematicsError(ValueError):
    """Fingertip targets or strokes the gripper cannot reach."""


@dataclass(frozen=True)
class DeltaGeometry:
    """The mini-Delta's dimensions (cm), as built by the original lab."""

    actuator_radius_cm: float = 1.0
    link_cm: float = 6.0
    z_offset_cm: float = 6.0
    max_tip_radius_cm: float = 2.0

    def actuators(self, finger: int) -> np.ndarray:
        """(3, 2) actuator xy positions (cm) of finger 0 or 1."""
        angles = FIRST_FINGER_ANGLES_DEG if finger == 0 else SECOND_FINGER_ANGLES_DEG
        rad = np.radians(angles)
        return self.actuator_radius_cm * np.column_stack([np.cos(rad), np.sin(rad)])


DEFAULT_GEOMETRY = DeltaGeometry()


def clamp_tip(x: float, y: float, max_radius: float) -> tuple[float, float]:
    """Pull a fingertip xy back onto the circle of ``max_radius`` if outside it."""
    r = math.hypot(x, y)
    if r <= max_radius:
        return x, y
    return x * max_radius / r, y * max_radius / r


def finger_strokes(tip: Sequence[float], finger: int,
                   geometry: DeltaGeometry = DEFAULT_GEOMETRY) -> list[float]:
    """Strokes (m) of one finger's three actuators for a fingertip at ``tip`` (cm).

    The tip's xy is clamped to ``geometry.max_tip_radius_cm`` from the axis and
    the strokes are clipped to the actuators' travel.
    """
    x, y, z = (float(v) for v in tip)
    if not all(math.isfinite(v) for v in (x, y, z)):
        raise KinematicsError(f"finger {finger}: fingertip {list(tip)} is not finite")
    x, y = clamp_tip(x, y, geometry.max_tip_radius_cm)
    top = z + geometry.z_offset_cm
    strokes = []
    for ax, ay in geometry.actuators(finger):
        d2 = (x - ax) ** 2 + (y - ay) ** 2
        reach = geometry.link_cm ** 2 - d2
        if reach < 0:  # cannot happen with the default clamp; guards odd geometries
            raise KinematicsError(f"finger {finger}: fingertip ({x}, {y}) is out of the links' reach")
        s_cm = top - math.sqrt(reach)
        strokes.append(min(max(s_cm / 100.0, STROKE_MIN_M), STROKE_MAX_M))
    return strokes


def inverse(fingertips: Sequence[float], geometry: DeltaGeometry = DEFAULT_GEOMETRY) -> list[float]:
    """Six actuator strokes (m) for both fingertips ``[x0, y0, z0, x1, y1, z1]`` (cm)."""
    if len(fingertips) != 6:
        raise KinematicsError(f"expected 6 fingertip coordinates (cm), got {len(fingertips)}")
    return finger_strokes(fingertips[:3], 0, geometry) + finger_strokes(fingertips[3:], 1, geometry)


def finger_tip(strokes_m: Sequence[float], finger: int,
               geometry: DeltaGeometry = DEFAULT_GEOMETRY) -> list[float]:
    """Fingertip (cm) of one finger for its three actuator strokes (m).

    Solves the three link-sphere equations; of the two intersections the one
    above the carriages is the real fingertip.
    """
    s = np.asarray(strokes_m, dtype=float)
    if s.shape != (3,) or not np.isfinite(s).all():
        raise KinematicsError(f"finger {finger}: strokes {list(strokes_m)} m are not 3 finite numbers")
    xy = geometry.actuators(finger)
    centres = np.column_stack([xy, s * 100.0])
    p1, p2, p3 = centres
    # Standard trilateration in a frame with p1 at the origin.
    ex = p2 - p1
    d = np.linalg.norm(ex)
    ex /= d
    i = ex @ (p3 - p1)
    ey = p3 - p1 - i * ex
    ey /= np.linalg.norm(ey)
    ez = np.cross(ex, ey)
    j = ey @ (p3 - p1)
    r = geometry.link_cm
    u = d / 2.0  # all three spheres have the same radius
    v = (i * i + j * j) / (2 * j) - (i / j) * u
    w2 = r * r - u * u - v * v
    if w2 < 0:
        raise KinematicsError(f"finger {finger}: strokes {list(strokes_m)} m leave the links unable to meet")
    base = p1 + u * ex + v * ey
    a, b = base + math.sqrt(w2) * ez, base - math.sqrt(w2) * ez
    top = a if a[2] > b[2] else b
    return [float(top[0]), float(top[1]), float(top[2] - geometry.z_offset_cm)]


def forward(strokes_m: Sequence[float], geometry: DeltaGeometry = DEFAULT_GEOMETRY) -> list[float]:
    """Both fingertips ``[x0, y0, z0, x1, y1, z1]`` (cm) for six strokes (m)."""
    if len(strokes_m) != 6:
        raise KinematicsError(f"expected 6 strokes (m), got {len(strokes_m)}")
    return finger_tip(strokes_m[:3], 0, geometry) + finger_tip(strokes_m[3:], 1, geometry)


def open_fingertips(push_cm: float = 1.7, z_cm: float = 3.0) -> list[float]:
    """The original's open pose ``[-pf, 0, 3, pf, 0, 3]`` (cm)."""
    return [-push_cm, 0.0, z_cm, push_cm, 0.0, z_cm]


def close_fingertips(push_cm: float = 1.7, z_cm: float = 3.0) -> list[float]:
    """The original's pinch pose ``[pf, 0, 3, -pf, 0, 3]`` (cm)."""
    return [push_cm, 0.0, z_cm, -push_cm, 0.0, z_cm]
