"""What a pinch does to the skin: zero when open, grows and saturates with layers,
class 0 distinct, cloths different, small slow change within a grasp."""

import numpy as np
import pytest

from hw_daemons.world import CLOTHS, ManualClock, World, get_cloth
from hw_daemons.world.tactile import ContactBank, TactileModel

START = (0.45, 0.0, 0.26)


def close_at(world, height):
    x, y, z = START
    world.set_ee_position(x, y, z)
    world.set_ee_position(x, y, height)
    world.set_ee_position(x + 0.04, y, height)
    world.set_ee_position(x + 0.04, y, height + 0.02)
    world.set_gripper_closed(True)


def draws(cloth, layers, n=300, seed=0):
    model, rng = TactileModel(), np.random.default_rng(seed)
    return np.array([model.draw(get_cloth(cloth), layers, 0.0, rng).start_uT for _ in range(n)])


def test_zero_when_open_or_before_any_grasp():
    world = World(seed=0, clock=ManualClock(), start=START)
    assert np.array_equal(world.tactile_delta(), np.zeros(15))
    close_at(world, 0.237)
    assert np.abs(world.tactile_delta()).max() > 10.0
    world.set_gripper_closed(False)
    delta = world.tactile_delta()
    assert delta.shape == (15,) and not delta.any()


def test_a_pinch_changes_the_channels_by_tens_to_hundreds_of_uT():
    world = World(seed=1, clock=ManualClock(), start=START)
    for h in (0.245, 0.237, 0.235, 0.230):
        world.reset_stack()
        close_at(world, h)
        world.clock.advance(0.2)
        per_chip = np.linalg.norm(world.tactile_delta().reshape(5, 3), axis=1)
        assert 20.0 < per_chip.mean() < 1500.0
        world.set_gripper_closed(False)


def test_more_layers_more_signal_saturating(monkeypatch):
    # a fully seated wad: partial seating (below) is a separate effect
    monkeypatch.setattr("hw_daemons.world.tactile.PARTIAL_MAX", 0.0)
    norms = [np.linalg.norm(draws("gray_towel", k), axis=1).mean() for k in (1, 2, 3)]
    assert norms[0] < norms[1] < norms[2]
    assert norms[2] - norms[1] < norms[1] - norms[0]


def test_a_three_layer_wad_often_seats_partly_and_feels_like_fewer():
    # the paper's Table I reads about a quarter of 3-layer readings as "1 layer"
    model = TactileModel()
    assert model.partial_probability(2 * 4.5) == 0.0                # two gray layers seat fully
    assert 0.4 <= model.partial_probability(3 * 4.5) <= 0.75
    one, three = (np.linalg.norm(draws("gray_towel", k, n=600), axis=1) for k in (1, 3))
    like_one = np.mean(three < np.percentile(one, 90))
    assert 0.1 < like_one < 0.5


def test_the_real_skin_saturates_with_force():
    bank = ContactBank()
    mags = [np.linalg.norm(bank.pattern((8.0, 8.0), 2.0, f)) for f in (1.0, 2.0, 4.0, 8.0, 16.0)]
    assert all(a < b for a, b in zip(mags[:4], mags[1:4]))
    assert mags[4] == pytest.approx(mags[3])                # beyond the hardest recorded press
    assert mags[3] - mags[2] < 2 * (mags[2] - mags[1])    # gains shrink per doubling


def test_no_cloth_pinch_is_distinct_from_every_cloth_pinch():
    zero = draws("gray_towel", 0)
    c0 = zero.mean(0)
    for k in (1, 2, 3):
        other = draws("gray_towel", k, seed=k)
        ck = other.mean(0)
        # nearest-centroid: draws are nearer their own class's centre (a thick,
        # unevenly folded wad rarely lands anywhere, but never does bare skin)
        assert np.all(np.linalg.norm(zero - c0, axis=1) < np.linalg.norm(zero - ck, axis=1))
        assert np.mean(np.linalg.norm(other - ck, axis=1) < np.linalg.norm(other - c0, axis=1)) > 0.95


def test_cloths_look_different():
    base = draws("gray_towel", 1).mean(0)
    for name in CLOTHS:
        if name != "gray_towel":
            assert np.linalg.norm(draws(name, 1).mean(0) - base) > 50.0


def test_varies_from_grasp_to_grasp():
    p = draws("gray_towel", 1, n=50)
    assert np.std(p, axis=0).mean() > 10.0


def test_small_slow_change_within_a_grasp():
    world = World(seed=2, clock=ManualClock(), start=START)
    close_at(world, 0.236)
    readings = []
    for _ in range(400):
        world.clock.advance(1 / 400)
        readings.append(world.tactile_delta())
    r = np.array(readings)
    step = np.abs(np.diff(r, axis=0)).max()
    assert step < 5.0                                   # reading to reading: below the sensor noise
    assert 0 < np.abs(r[-1] - r[0]).max() < 0.6 * np.abs(r[0]).max()   # the cloth settles, a bit


def test_what_slips_out_changes_what_the_skin_feels():
    world = World(seed=3, cloth="patterned_cloth", clock=ManualClock(), start=START)
    for _ in range(200):
        world.reset_stack()
        close_at(world, 0.233)
        before = world.tactile_delta()
        world.set_ee_position(START[0] + 0.04, 0.0, 0.233 + 0.06)
        truth = world.ground_truth()
        if truth["slipped"]:
            assert truth["holding"] < truth["layers_pinched"]
            assert not np.allclose(world.tactile_delta(), before)
            return
        world.set_gripper_closed(False)
    pytest.fail("no slip in 200 grasps of slippery cloth")
