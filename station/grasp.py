"""The paper's grasp protocol as robot steps: approach, slide, lift, close, record, release.

Each step is announced (a ``Step`` event) and checked against the run's cancel
token before and after; the token goes into the rig call itself, so an abort
or an emergency stop ends a wait at once. Training episodes and trial
attempts use the same approach (``approach_and_close``).
"""

from __future__ import annotations

from typing import Callable

from station.events import EngineEvent, Step
from station.policies import Heights
from station.rig import Frames, NotSimulated, Readings, Rig
from station.run_control import Run, RunControl

#: Durations on the skin's clock (s).
BASELINE_S = 0.1       # pre-contact readings kept for tare
EPISODE_S = 1.0        # readings recorded while closed in a training episode
DECISION_S = 0.45      # the attempt's decision window (~160 readings at 400 Hz, ~22 frames at 50/s)
#: Camera frames kept of a training episode's second, evenly spaced: the grasp is still, so
#: neighbouring frames differ by sensor noise only (0.9 MB each at 640 x 480). A decision
#: window keeps every frame (the decision was made on all of them).
EPISODE_FRAMES = 10

#: Ground-truth fields kept in the log (the world's full state is larger).
TRUTH_FIELDS = ("cloth", "layers_pinched", "layers_held", "slipped", "crumpled",
                "entry_height_m", "holding")


class GraspSteps:
    """The protocol's steps on a rig.

    Parameters
    ----------
    rig : Rig
    heights : Heights
        ``d_slide``, ``d_lift`` and ``final_lift`` are read.
    emit : callable
        ``emit(Step(name))`` before each step.
    control : RunControl
        A paused run waits before its next step.
    """

    def __init__(self, rig: Rig, heights: Heights, emit: Callable[[EngineEvent], None],
                 control: RunControl):
        self.rig = rig
        self.heights = heights
        self._emit = emit
        self.control = control

    def step(self, run: Run, name: str, fn: Callable, *args):
        """One step: held while the run is paused, checked, announced, given the run's token,
        checked again."""
        self.control.hold(run)
        run.check()
        self._emit(Step(name))
        result = fn(*args, cancel=run.cancel)
        run.check()
        return result

    def approach_and_close(self, run: Run, height: float) -> Readings:
        """Open, start pose, down to ``height``, slide in, lift, the baseline, close.

        Returns the baseline: readings just before the fingers close (for tare).
        """
        h, rig = self.heights, self.rig
        self.step(run, "open", rig.open_gripper)
        self.step(run, "start_pose", rig.start_pose)
        self.step(run, "down", rig.move, 0.0, 0.0, height - rig.start_z())
        self.step(run, "slide", rig.move, h.d_slide, 0.0, 0.0)
        self.step(run, "lift", rig.move, 0.0, 0.0, h.d_lift)
        baseline = self.step(run, "baseline", rig.baseline, BASELINE_S)
        self.step(run, "close", rig.close_gripper)
        return baseline

    def record(self, run: Run, seconds: float) -> Readings:
        return self.step(run, "record", self.rig.record, seconds)

    def frames(self, run: Run, window: Readings, keep: int | None = None) -> Frames | None:
        """The camera's frames of a recorded window (``keep`` evenly spaced; None: no camera)."""
        return self.rig.frames(window, keep, cancel=run.cancel)

    def final_lift(self, run: Run) -> None:
        self.step(run, "final_lift", self.rig.move, 0.0, 0.0, self.heights.final_lift)

    def open(self, run: Run) -> None:
        self.step(run, "open", self.rig.open_gripper)

    def release(self, run: Run) -> None:
        """Open the fingers and go back to the start pose."""
        self.step(run, "open", self.rig.open_gripper)
        self.step(run, "start_pose", self.rig.start_pose)

    def start_pose(self, run: Run) -> None:
        self.step(run, "start_pose", self.rig.start_pose)

    def safe_open(self) -> None:
        """After a run was cut short: open the fingers (no other motion, no token). Errors are swallowed."""
        try:
            self.rig.open_gripper()
        except Exception:
            pass

    def truth(self) -> dict | None:
        """The simulator's ground truth now (the fields kept in the log), or ``None`` on a real robot."""
        if not self.rig.simulated:
            return None
        try:
            truth = self.rig.ground_truth()
        except NotSimulated:
            return None
        return {k: truth[k] for k in TRUTH_FIELDS if k in truth}
