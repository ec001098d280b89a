"""The mini-Delta gripper: firmware protocol, kinematics, serial driver, simulation, daemon."""
