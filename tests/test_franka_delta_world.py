"""The simulated arm and gripper drive the shared world: one attempt of the lab's protocol."""

import pytest

from hw_daemons.delta.kinematics import close_fingertips, inverse, open_fingertips
from hw_daemons.delta.sim import SimDelta
from hw_daemons.franka.sim import SimArm
from hw_daemons.world import ManualClock, World


def test_one_attempt_pinches_layers_in_the_world():
    world = World(seed=3, clock=ManualClock(), start=(0.45, 0.0, 0.26))
    arm = SimArm(world=world, start=(0.45, 0.0, 0.26))
    gripper = SimDelta(world=world)
    arm.connect()
    gripper.connect()
    t0 = world.clock.now()
    arm.move_relative(0.0, 0.0, 0.237 - 0.26, 0.1)        # down to the 1-layer height
    arm.move_relative(0.04, 0.0, 0.0, 0.1)                 # slide into the stack
    gripper.send_strokes(inverse(close_fingertips()), pinch=True)
    truth = world.ground_truth()
    assert truth["gripper_closed"] is True and truth["grasps"] == 1
    assert truth["ee_position"] == pytest.approx([0.49, 0.0, 0.237])
    # the slide reached the world: the layers above 0.237 m (the edge's waviness moves it
    # by under a millimetre, so by one layer at most) are between the fingers
    nominal = world.stack.layers_below(0.237)
    assert nominal >= 1
    assert truth["layers_pinched"] == truth["holding"]
    assert abs(truth["layers_pinched"] - nominal) <= 1 and truth["layers_pinched"] >= 1
    assert truth["entry_height_m"] == pytest.approx(0.237, abs=1e-6)
    assert world.clock.now() - t0 > 1.0                    # the attempt took realistic sim time
    gripper.send_strokes(inverse(open_fingertips()), pinch=False)
    assert world.ground_truth()["holding"] == 0
    # the same attempt well above the stack closes on nothing
    arm.move_to_start(0.1)
    arm.move_relative(0.0, 0.0, 0.255 - 0.26, 0.1)
    arm.move_relative(0.04, 0.0, 0.0, 0.1)
    gripper.send_strokes(inverse(close_fingertips()), pinch=True)
    assert world.ground_truth()["layers_pinched"] == 0 and world.ground_truth()["grasps"] == 2
