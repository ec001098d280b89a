"""What grasps pinch and hold, from many seeded grasps of the lab's protocol."""

import numpy as np
import pytest

from hw_daemons.world import ManualClock, World

START = (0.45, 0.0, 0.26)


def grasp(world, height, final_lift=True):
    """Down to height, slide 4 cm in, lift 2 cm, close [, lift 4 cm]; returns the truth."""
    x, y, z = START
    world.set_ee_position(x, y, z)
    world.set_ee_position(x, y, height)
    world.set_ee_position(x + 0.04, y, height)
    world.set_ee_position(x + 0.04, y, height + 0.02)
    world.set_gripper_closed(True)
    world.clock.advance(0.5)
    if final_lift:
        world.set_ee_position(x + 0.04, y, height + 0.06)
    truth = world.ground_truth()
    world.set_gripper_closed(False)
    world.set_ee_position(x, y, z)
    return truth


def many(world, height, n, **kw):
    out = []
    for _ in range(n):
        world.reset_stack()
        out.append(grasp(world, height, **kw))
    return out


def test_more_layers_the_deeper_the_grasp():
    world = World(seed=2, clock=ManualClock(), start=START)
    heights = [0.245, 0.241, 0.239, 0.237, 0.235, 0.233, 0.231, 0.228]
    # the layers the fingertip got under (a crumpled lowest layer counts): from
    # 0.233 down that is all three, and the 5 % crumples are their own test below
    means = [np.mean([t["layers_pinched"] + t["crumpled"] for t in many(world, h, 150, final_lift=False)])
             for h in heights]
    assert all(a <= b for a, b in zip(means, means[1:])), means
    assert means[0] == 0 and means[-1] > 2.8


def test_uncertain_near_a_boundary_certain_far_from_it():
    world = World(seed=3, clock=ManualClock(), start=START)
    near = {t["layers_pinched"] for t in many(world, 0.237, 200, final_lift=False)}
    far = {t["layers_pinched"] for t in many(world, 0.250, 100, final_lift=False)}
    assert {0, 1, 2} <= near
    assert far == {0}


def test_open_loop_heights_succeed_about_as_often_as_in_the_paper():
    world = World(seed=4, clock=ManualClock(), start=START)
    one = np.mean([t["layers_held"] == 1 for t in many(world, 0.237, 800)])
    two = np.mean([t["layers_held"] == 2 for t in many(world, 0.235, 800)])
    assert 0.55 <= one <= 0.78        # paper 6/10
    assert 0.55 <= two <= 0.78        # paper 7/10
    start = np.mean([t["layers_pinched"] == 0 for t in many(world, 0.239, 400)])
    assert start > 0.5                # the feedback start usually pinches nothing


def test_two_layers_are_harder_to_pinch_than_one():
    world = World(seed=5, clock=ManualClock(), start=START)
    heights = np.round(np.arange(0.240, 0.2315, -0.0005), 4)
    p1, p2, crumples = [], [], 0
    for h in heights:
        ts = many(world, h, 150, final_lift=False)
        p1.append(np.mean([t["layers_pinched"] == 1 for t in ts]))
        p2.append(np.mean([t["layers_pinched"] == 2 for t in ts]))
        crumples += sum(t["crumpled"] for t in ts)
    assert max(p2) < max(p1)
    assert crumples > 0


def test_slip_happens_during_the_final_lift_more_for_two_layers_and_slippery_cloth():
    rates = {}
    for cloth in ("gray_towel", "patterned_cloth"):
        world = World(seed=6, cloth=cloth, clock=ManualClock(), start=START)
        by_pinch = {1: [], 2: []}
        for h in (0.237, 0.235, 0.233):
            for t in many(world, h, 350):
                if t["layers_pinched"] in by_pinch:
                    by_pinch[t["layers_pinched"]].append(t["slipped"])
                assert t["layers_held"] <= t["layers_pinched"]
                assert t["slipped"] == (t["layers_held"] < t["layers_pinched"])
        rates[cloth] = {k: np.mean(v) for k, v in by_pinch.items()}
    assert rates["gray_towel"][1] < rates["gray_towel"][2]
    assert rates["gray_towel"][1] < 0.08                       # feedback reaches 1 layer reliably
    assert rates["patterned_cloth"][1] > rates["gray_towel"][1]
    assert rates["patterned_cloth"][2] > rates["gray_towel"][2]


def test_no_slip_without_the_final_lift():
    world = World(seed=7, cloth="patterned_cloth", clock=ManualClock(), start=START)
    ts = many(world, 0.233, 300, final_lift=False)
    assert not any(t["slipped"] for t in ts)
    assert all(t["layers_held"] == t["layers_pinched"] for t in ts)


def test_closing_outside_the_stack_pinches_nothing():
    world = World(seed=0, clock=ManualClock(), start=START)
    world.set_ee_position(0.45, 0.0, 0.230)       # low, but never slid in
    world.set_gripper_closed(True)
    truth = world.ground_truth()
    assert truth["layers_pinched"] == 0 and truth["entry_height_m"] is None
    world.set_gripper_closed(False)
    # sliding in and back out again forgets the entry
    world.set_ee_position(0.49, 0.0, 0.230)
    world.set_ee_position(0.45, 0.0, 0.230)
    world.set_gripper_closed(True)
    assert world.ground_truth()["layers_pinched"] == 0


def test_entry_height_is_where_the_finger_crossed_the_edge():
    world = World(seed=0, clock=ManualClock(), start=START)
    world.set_ee_position(0.45, 0.0, 0.236)
    world.set_ee_position(0.49, 0.0, 0.236)       # one report for the whole slide
    world.set_ee_position(0.49, 0.0, 0.256)
    world.set_gripper_closed(True)
    assert world.ground_truth()["entry_height_m"] == pytest.approx(0.236)


def test_ground_truth_reports_the_last_grasp_after_opening():
    world = World(seed=8, clock=ManualClock(), start=START)
    assert world.ground_truth()["layers_pinched"] is None
    t = grasp(world, 0.235)
    after = world.ground_truth()
    assert after["gripper_closed"] is False and after["holding"] == 0
    assert after["layers_held"] == t["layers_held"] and after["grasps"] == 1
    for key in ("cloth", "layers_pinched", "layers_held", "slipped", "stack"):
        assert key in after


def test_bad_position_is_refused_and_loses_nothing():
    world = World(seed=0, clock=ManualClock(), start=START)
    world.set_ee_position(0.45, 0.0, 0.237)
    with pytest.raises(ValueError, match="non-finite position"):
        world.set_ee_position(float("nan"), 0.0, 0.237)
    assert world.ground_truth()["ee_position"] == pytest.approx([0.45, 0.0, 0.237])


def test_same_seed_same_calls_same_world():
    def run(seed):
        world = World(seed=seed, clock=ManualClock(), start=START)
        out = []
        for h in (0.239, 0.237, 0.235, 0.233, 0.231) * 4:
            world.reset_stack()
            t = grasp(world, h, final_lift=False)
            world.set_gripper_closed(True)
            world.clock.advance(0.01)
            out.append((t["layers_pinched"], t["stack"]["top_z"], tuple(world.tactile_delta())))
            world.set_gripper_closed(False)
        return out

    assert run(11) == run(11)
    assert run(11) != run(12)


def test_tactile_stream_does_not_change_grasp_outcomes():
    """Separate streams: reading the skin more often leaves outcomes alone."""
    def outcomes(reads):
        world = World(seed=9, clock=ManualClock(), start=START)
        res = []
        for h in (0.237, 0.235, 0.233) * 10:
            world.reset_stack()
            t = grasp(world, h)
            for _ in range(reads):
                world.tactile_delta()
            res.append((t["layers_pinched"], t["layers_held"]))
        return res

    assert outcomes(0) == outcomes(5)


@pytest.mark.parametrize("start", [(0.45, 0.0), (float("nan"), 0.0, 0.26), (0.45, 0.0, float("inf"))])
def test_a_start_pose_that_is_not_three_finite_numbers_is_refused(start):
    from hw_daemons.world import World

    with pytest.raises(ValueError, match="sim.start .* must be 3 finite numbers"):
        World(seed=0, start=start)


def test_two_layers_close_above_the_third_drag_its_edge_in_felt_but_not_held():
    # why two layers sometimes read as three (the paper's Table I: 2 -> 3 = 0.100)
    world = World(seed=12, clock=ManualClock(), start=START)
    dragged, two = [], 0
    for t in many(world, 0.2348, 600):
        if t["layers_pinched"] == 2:
            two += 1
            if t["dragged"]:
                dragged.append(t)
    assert 0.05 < len(dragged) / two < 0.5
    assert all(0.0 < t["dragged"] <= 1.0 and t["layers_held"] <= 2 for t in dragged)
    high = [t for t in many(world, 0.2365, 300, final_lift=False) if t["layers_pinched"] == 2]
    assert high and not any(t["dragged"] for t in high)      # far above the third: no drag


def test_a_dragged_edge_makes_two_layers_feel_like_three(monkeypatch):
    from hw_daemons.world import get_cloth
    from hw_daemons.world.tactile import TactileModel

    monkeypatch.setattr("hw_daemons.world.tactile.PARTIAL_MAX", 0.0)   # three fully seated
    model, gray = TactileModel(), get_cloth("gray_towel")

    def mean_pattern(layers, dragged=0.0, n=200):
        rng = np.random.default_rng(layers)
        return np.mean([model.draw(gray, layers, 0.0, rng, dragged=dragged).start_uT
                        for _ in range(n)], axis=0)
    two, three, two_dragged = mean_pattern(2), mean_pattern(3), mean_pattern(2, dragged=1.0)
    assert np.linalg.norm(two_dragged - three) < np.linalg.norm(two - three)


def test_letting_go_of_two_layers_shuts_the_gap_below_the_second_until_relaid():
    # the paper's Fig. 4: after an action the gap between the second and third
    # layers is smaller, so later attempts of a trial catch two layers less often
    def two_layer_rate(released_before, n=500):
        world = World(seed=13, clock=ManualClock(), start=START)
        hits = 0
        for _ in range(n):
            world.reset_stack()
            for _ in range(released_before):
                grasp(world, 0.2315, final_lift=False)        # three layers, let go
            hits += grasp(world, 0.2352, final_lift=False)["layers_pinched"] == 2
        return hits / n

    first, later = two_layer_rate(0), two_layer_rate(2)
    assert later < first - 0.15
    world = World(seed=14, clock=ManualClock(), start=START)
    b0 = world.ground_truth()["stack"]["boundaries_m"]
    grasp(world, 0.2315, final_lift=False)
    shut = world.ground_truth()["stack"]
    assert shut["gap_shut_m"] > 0 and shut["boundaries_m"][2] > b0[2]
    assert shut["boundaries_m"][:2] == b0[:2]
    grasp(world, 0.245, final_lift=False)                       # nothing pinched: nothing shuts
    assert world.ground_truth()["stack"]["gap_shut_m"] == shut["gap_shut_m"]
    world.reset_stack()                                         # the operator re-lays the stack
    assert world.ground_truth()["stack"]["gap_shut_m"] == 0


def test_the_soft_gray_top_layer_rides_over_a_fingertip_aimed_high_in_it():
    # the lab's one-layer height 0.237 misses the gray towel's top layer a good part of the
    # time (the paper's Fixed-Open-Loop 6/10 and Feedback-Tactile's 3.1 attempts from 0.239)
    world = World(seed=15, clock=ManualClock(), start=START)
    layers = [t["layers_pinched"] for t in many(world, 0.237, 400, final_lift=False)]
    missed, one = layers.count(0) / len(layers), layers.count(1) / len(layers)
    assert 0.3 < missed < 0.55 and one > missed
    stack = world.stack
    t1 = stack.layer_thickness_m[0]
    assert stack.boundaries()[0] == pytest.approx(stack.top_z - t1 / 2 - 0.0002)
