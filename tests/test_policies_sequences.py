"""The grasp policies' height sequences, as the paper and the lab's configs define them."""

import random

import pytest

from station.policies import (FEEDBACK_TACTILE, FIXED_OPEN_LOOP, RANDOM_TACTILE, Heights,
                              make_policy)


def run(policy, decisions):
    heights = [policy.next_height(None)]
    actions = []
    for d in decisions:
        h = policy.next_height(d)
        actions.append(policy.last_action)
        if h is None:
            break
        heights.append(h)
    return heights, actions


def test_fixed_open_loop_one_grasp_at_hand_tuned_height():
    for k, h in ((1, 0.237), (2, 0.235)):
        heights, actions = run(make_policy(FIXED_OPEN_LOOP, k), [3, 3, 3])
        assert heights == [h]
        assert actions == ["lift"]  # ends after the lift whatever the classifier said


def test_feedback_steps_two_mm_by_the_decision():
    p = make_policy(FEEDBACK_TACTILE, 2)
    heights, actions = run(p, [1, 1, 3, 2])
    assert heights == [0.239, 0.237, 0.235, 0.237]
    assert actions == ["deeper", "deeper", "shallower", "lift"]


def test_feedback_too_many_layers_goes_higher():
    heights, actions = run(make_policy(FEEDBACK_TACTILE, 1), [2, 3, 1])
    assert heights == [0.239, 0.241, 0.243]
    assert actions == ["shallower", "shallower", "lift"]


def test_feedback_exhausts_after_ten_attempts_and_never_goes_below_three_layers():
    heights, actions = run(make_policy(FEEDBACK_TACTILE, 1), [0] * 20)
    assert len(heights) == 10
    assert actions[-1] == "stop" and actions[:-1] == ["deeper"] * 9
    assert heights[:6] == [0.239, 0.237, 0.235, 0.233, 0.231, 0.229]
    assert heights[6:] == [0.228] * 4  # clamped at h(3): not into the table
    up, _ = run(make_policy(FEEDBACK_TACTILE, 1), [3] * 20)
    assert max(up) == 0.245


def test_random_tactile_draws_in_range_until_k_and_is_seeded():
    a, acts = run(make_policy(RANDOM_TACTILE, 1, rng=random.Random(5)), [0, 2, 3, 1])
    b, _ = run(make_policy(RANDOM_TACTILE, 1, rng=random.Random(5)), [0, 2, 3, 1])
    assert a == b and len(a) == 4
    assert all(0.233 <= h <= 0.239 for h in a)
    assert acts == ["redraw", "redraw", "redraw", "lift"]


def test_heights_from_config_lists_and_ranges():
    h = Heights.from_config({"heights": {"open_loop": [0.240, 0.236, 0.230],
                                         "random_range": [0.230, 0.241], "step": 0.003,
                                         "max_attempts": 4}})
    assert h.open_loop == {1: 0.240, 2: 0.236, 3: 0.230}
    assert (h.random_low, h.random_high, h.step, h.max_attempts) == (0.230, 0.241, 0.003, 4)
    heights, actions = run(make_policy(FEEDBACK_TACTILE, 1, h), [0] * 10)
    assert len(heights) == 4 and actions[-1] == "stop"


def test_unknown_method_is_named():
    with pytest.raises(ValueError, match="Feedback-Sonar"):
        make_policy("Feedback-Sonar", 1)


def test_the_image_methods_take_their_tactile_twins_heights_and_the_camera_decides():
    from analysis.vocabulary import FEEDBACK_IMAGE, METHODS, RANDOM_IMAGE
    from station.policies import POLICIES

    assert tuple(POLICIES) == METHODS                          # all five, in the paper's order
    decisions = [0, 3, 2, 0, 1]
    for image, tactile in ((FEEDBACK_IMAGE, FEEDBACK_TACTILE), (RANDOM_IMAGE, RANDOM_TACTILE)):
        a = run(make_policy(image, 1, rng=random.Random(4)), decisions)
        b = run(make_policy(tactile, 1, rng=random.Random(4)), decisions)
        assert a == b
        assert make_policy(image, 1).sensor == "image" and make_policy(tactile, 1).sensor == "tactile"
    assert make_policy(FIXED_OPEN_LOOP, 1).sensor is None
