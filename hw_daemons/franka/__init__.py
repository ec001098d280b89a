"""The Franka arm: backend interface and safety limits, franky backend, simulation, daemon."""
