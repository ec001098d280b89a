"""Fingertip <-> stroke kinematics: round trips, the original geometry, clamping."""

import math

import numpy as np
import pytest

from hw_daemons.delta import kinematics as k


def _random_tips(rng, n):
    tips = []
    while len(tips) < n:
        t = rng.uniform([-1.9, -1.9, 0.5, -1.9, -1.9, 0.5], [1.9, 1.9, 5.0, 1.9, 1.9, 5.0])
        if math.hypot(t[0], t[1]) < 2 and math.hypot(t[3], t[4]) < 2:
            tips.append(list(t))
    return tips


def test_forward_inverts_inverse_within_workspace():
    rng = np.random.default_rng(7)
    for tips in _random_tips(rng, 200):
        back = k.forward(k.inverse(tips))
        assert np.allclose(back, tips, atol=1e-6), tips


def test_inverse_inverts_forward():
    strokes = [0.030, 0.032, 0.035, 0.036, 0.031, 0.033]
    assert np.allclose(k.inverse(k.forward(strokes)), strokes, atol=1e-9)


def test_matches_the_original_closed_form():
    # The original: z' = z + 6; s = z' - sqrt(36 - d^2) per actuator, cm -> m.
    x, y, z = 0.7, -0.4, 3.2
    expected = []
    for ax, ay in [(-1, 0), (0.5, math.sqrt(3) / 2), (0.5, -math.sqrt(3) / 2)]:
        expected.append(((z + 6) - math.sqrt(36 - (ax - x) ** 2 - (ay - y) ** 2)) / 100)
    assert np.allclose(k.finger_strokes([x, y, z], 0), expected)
    # Second finger: actuators rotated by 180 degrees.
    mirrored = k.finger_strokes([-x, -y, z], 1)
    assert np.allclose(mirrored, expected)


def test_open_and_close_poses():
    assert k.open_fingertips() == [-1.7, 0, 3, 1.7, 0, 3]
    assert k.close_fingertips(2.0) == [2.0, 0, 3, -2.0, 0, 3]
    open_s, close_s = k.inverse(k.open_fingertips()), k.inverse(k.close_fingertips())
    assert open_s != close_s
    assert all(0.0002 <= s <= 0.0998 for s in open_s + close_s)


def test_fingertip_xy_clamped_to_two_cm():
    far = k.inverse([5.0, 0, 3, 0, 0, 3])
    edge = k.inverse([2.0, 0, 3, 0, 0, 3])
    assert np.allclose(far, edge)
    assert np.allclose(k.forward(far)[:3], [2.0, 0, 3], atol=1e-6)


def test_strokes_clipped_to_travel():
    low = k.inverse([0, 0, -10, 0, 0, -10])
    assert all(s == pytest.approx(0.0002) for s in low)


def test_bad_input_named():
    with pytest.raises(k.KinematicsError, match="6 fingertip"):
        k.inverse([0, 0, 3])
    with pytest.raises(k.KinematicsError, match="finger 1.*not finite"):
        k.inverse([0, 0, 3, 0, float("nan"), 3])
