"""The stack as the operator lays it, and which layers a fingertip catches."""

import numpy as np
import pytest

from hw_daemons.world import CLOTHS, ManualClock, World, get_cloth
from hw_daemons.world.stack import MAX_HEIGHT_VARIATION, lay_stack, nominal_top


def test_reset_stack_varies_the_height_by_at_most_1_5_mm():
    for name in CLOTHS:
        world = World(seed=1, cloth=name, clock=ManualClock())
        tops, firsts = [], []
        for _ in range(400):
            world.reset_stack()
            s = world.ground_truth()["stack"]
            tops.append(s["top_z"])
            firsts.append(s["layer_thickness_m"][0])
        assert max(tops) - min(tops) <= MAX_HEIGHT_VARIATION + 1e-9
        assert max(tops) - min(tops) > 0.001             # it does vary, by most of the range
        assert abs(np.mean(tops) - nominal_top(get_cloth(name), 4)) < 0.0002
        assert np.std(firsts) > 0                        # each layer jitters too


def test_reset_stack_can_change_the_cloth():
    world = World(seed=0, clock=ManualClock())
    world.reset_stack("white_towel")
    assert world.ground_truth()["cloth"] == "white_towel"
    world.reset_stack()
    assert world.ground_truth()["cloth"] == "white_towel"


def test_unknown_cloth_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown cloth 'silk'.*gray_towel"):
        World(seed=0, cloth="silk", clock=ManualClock())
    with pytest.raises(ValueError, match="unknown cloth"):
        World(seed=0, clock=ManualClock()).reset_stack("silk")


def test_boundaries_put_the_lab_heights_in_their_bands():
    stack = lay_stack(get_cloth("gray_towel"), 4, np.random.default_rng(0))
    b = stack.boundaries()
    assert list(b) == sorted(b, reverse=True) and len(b) == 3     # at most 3 of 4 layers
    assert stack.layers_below(0.245) == 0
    # the nominal stack (±0.75 mm) keeps the open-loop heights inside their bands
    assert b[1] - 0.00075 < 0.237 < b[0] + 0.00075 or stack.layers_below(0.237) == 1
    assert stack.layers_below(0.228) == 3
    assert stack.layers_below(0.20) == 3                 # the bottom layer lies flat: no gap under it


def test_a_stack_needs_three_layers():
    with pytest.raises(ValueError, match=">= 3 layers"):
        World(seed=0, n_layers=2, clock=ManualClock())
