"""The webcam beside the gripper: frames for the image classifiers (the paper's baselines).

- :mod:`.render` -- ``Renderer(width, height, seed)``: what a webcam ~30 cm away
  sees of the simulated world; ``render(CameraState.from_world(world), rng)``
  -> (h, w, 3) uint8 RGB, usable in-process without a daemon.
- :mod:`.sim` -- ``SimulatedCamera(world, seed, width, height, fps)``: frames
  due on the world's clock (50 per simulated second by default).
- :mod:`.opencv_camera` -- ``OpenCVCamera(device, width, height, fps)``: a USB
  webcam (the ``camera`` extra: opencv-python-headless, imported on connect).
- :mod:`.daemon` -- ``CameraDaemon`` and ``build(config, world)`` for
  ``singulate daemons``.

Importing this package imports nothing heavy; import the submodules.
"""
