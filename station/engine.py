"""The experiment engine: one session's log, its rig, and the parts that do the work.

The operator station (Textual UI), the headless runner and the simulation
studies all drive the robot through one ``Engine``. It owns a ``Rig``
(``station.rig``), a session log (``analysis.logs.SessionLog``), the tactile
classifier (``analysis.classifier.load_model``) and the image classifier
(``analysis.image_model.load_image_model``), and its parts write every step
to the log as it happens (camera frames beside it, ``analysis.frames``): the
log is the single source of truth.

The parts, each one job:

- ``engine.control`` (``station.run_control.RunControl``): the one busy flag,
  the pause when a daemon stops answering, the emergency stop, cancel tokens;
- ``engine.collection`` (``station.collection.Collection``): training
  episodes, labels, discards, undo;
- ``engine.experiments`` (``station.experiments.Experiments``): experiments,
  blinded trials, attempts, outcomes, the auto judge;
- both move the robot through ``station.grasp.GraspSteps``.

Threading
---------
Calls that move the robot (collecting, ``begin_trial``/``run_trial``,
``release``) block until done; call them from one worker thread. Only one runs
at a time (a second raises ``EngineBusy``). Aborting, stopping a batch, the
emergency stop, continuing a pause and every read-only call are safe from any
thread; a running trial notices an abort or stop within ~0.1 s.

Typical trial loop (the UI runs the blocking calls in a worker)::

    trials = engine.experiments
    trials.start_experiment(1, "gray_towel", trials_per_method=10)
    while not trials.current.finished:
        # the operator lays the cloth and confirms
        trials.begin_trial()            # draws the method (hidden), writes trial_start
        view = trials.run_trial()       # attempts; view.state == "awaiting_outcome"
        method = trials.record_outcome("success")   # or auto_judge() in the simulator
        trials.release()                # open the gripper, back to the start pose

Events
------
``engine.subscribe(callback)`` registers ``callback(event)`` for the
session's events (episodes, trials, steps; the classes in ``station.events``),
``engine.control.subscribe`` for the robot's (paused, resumed, emergency
stop, stop released). Callbacks run in the thread that emitted (a Textual app
hops to its own thread); their exceptions are swallowed and counted in
``subscribers.errors``: a broken display never breaks a trial.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Callable, Mapping

from analysis.allocation import KeyStore
from station.collection import Collection
from station.events import EngineEvent, Subscribers
from station.experiments import Experiments
from station.grasp import GraspSteps
from station.policies import Heights
from station.rig import Rig
from station.run_control import RunControl


class Engine:
    """A session on a rig: the log, and the parts that write it (see the module docstring).

    Parameters
    ----------
    rig : Rig
        ``DaemonRig`` (over the wire) or ``SimRig`` (in-process).
    log : analysis.logs.SessionLog
        The open session; anything with ``append(record) -> id``, ``records``
        and ``session_id``.
    config : mapping, optional
        The station config (``[heights]`` is read).
    model : optional
        A classifier from ``analysis.classifier.load_model``.
    image_model : optional
        An image classifier from ``analysis.image_model.load_image_model`` (the image methods).
    seed : int, optional
        Seeds the episode heights and batch orders.
    cloth : str, optional
        Cloth of training episodes and experiments; defaults to the session record's cloth.
    control : RunControl, optional
        Shared with other engines on the same rig (the station's bootstrap and
        session); a new one by default.
    """

    def __init__(self, rig: Rig, log, *, config: Mapping | None = None, model=None,
                 image_model=None, seed: int | None = None, cloth: str | None = None,
                 control: RunControl | None = None):
        self.rig = rig
        self.log = log
        self.config = config or {}
        self.heights = Heights.from_config(self.config)
        self.session_id = str(getattr(log, "session_id", "") or "")
        self.cloth = cloth or _session_record(log).get("cloth") or "gray_towel"
        self.subscribers = Subscribers()
        self.control = control if control is not None else RunControl(rig)
        self.steps = GraspSteps(rig, self.heights, self._emit, self.control)
        # frames go beside a log on disk; a study's log in memory keeps none
        save = self.save_frames if getattr(log, "path", None) is not None and rig.has_camera else None
        self.collection = Collection(self.steps, self.control, self._append, self._emit,
                                     self.heights, self.cloth, random.Random(seed), save)
        self.experiments = Experiments(self.steps, self.control, self._append,
                                       lambda: log.records, self._emit, self.heights, self.cloth,
                                       model, image_model, save)
        # the sealed allocations' keys: beside the logs folder for a session on disk
        # (``analysis.allocation.KeyStore``), in memory for a study's
        folder = getattr(log, "path", None)
        if folder is not None:
            self.experiments.keys = KeyStore.beside(Path(folder).parent)
        self.experiments.session_id = self.session_id

    # ------------------------------------------------------------ construction

    @classmethod
    def create(cls, logs_dir: str | Path, rig: Rig, *, cloth: str = "gray_towel",
               operator: str = "", config: Mapping | None = None, model=None,
               image_model=None, seed: int | None = None, session_id: str | None = None,
               control: RunControl | None = None) -> "Engine":
        """Start a new session under ``logs_dir`` and an engine writing to it."""
        from analysis.logs import SessionLog

        kwargs = {"cloth": cloth, "operator": operator, "config": config_dict(config)}
        if session_id:
            kwargs["session_id"] = session_id
        log = SessionLog.create(Path(logs_dir), **kwargs)
        return cls(rig, log, config=config, model=model, image_model=image_model, seed=seed,
                   cloth=cloth, control=control)

    @classmethod
    def resume(cls, session_dir: str | Path, rig: Rig, *, config: Mapping | None = None,
               model=None, image_model=None, seed: int | None = None,
               control: RunControl | None = None) -> "Engine":
        """Reopen a session and continue where it stopped.

        Every episode, label and trial in the log is restored. A trial with a
        ``trial_start`` but no outcome (the station died mid-trial) gets a
        ``trial_interrupted`` record. The last experiment's schedule is
        recomputed from its logged seed and continues after the trials
        already started.
        """
        from analysis.logs import SessionLog
        from analysis.session_state import fold_session

        log = SessionLog.open(Path(session_dir))
        engine = cls(rig, log, config=config, model=model, image_model=image_model, seed=seed,
                     control=control)
        state = fold_session(log.records, engine.session_id)   # the analysis' own reducer
        engine.collection.restore(state)
        engine.experiments.restore(state)
        return engine

    # ------------------------------------------------------------ the session

    @property
    def model(self):
        return self.experiments.model

    @model.setter
    def model(self, model) -> None:
        self.experiments.model = model

    @property
    def image_model(self):
        return self.experiments.image_model

    @image_model.setter
    def image_model(self, model) -> None:
        self.experiments.image_model = model

    @property
    def state(self) -> str:
        """``"stopped"``, ``"paused"``, ``"busy"``, ``"awaiting_outcome"`` or ``"idle"``."""
        state = self.control.state
        if state == "idle" and self.experiments.awaiting_outcome:
            return "awaiting_outcome"
        return state

    def subscribe(self, callback: Callable[[EngineEvent], None]) -> Callable[[], None]:
        """Call ``callback(event)`` for every session event; returns an unsubscribe function."""
        return self.subscribers.add(callback)

    def _emit(self, event: EngineEvent) -> None:
        self.subscribers.emit(event)

    def _append(self, record: dict) -> int:
        """Write a record. When the log cannot be written (its file vanished, the disk is full or
        read-only) the log holds the record and the run pauses with the log's message; continuing
        writes what it holds (``SessionLog.retry``), so nothing is lost."""
        from analysis.logs import LogWriteError

        try:
            return self.log.append(record)
        except LogWriteError as exc:
            self.control.pause(None, "log", str(exc), retry=self.log.retry)
            return exc.record_id

    def save_frames(self, run, frames, seal: tuple[str, str] | None = None) -> dict | None:
        """Write camera frames beside the log (``analysis.frames``), durably, before the record
        that refers to them; returns the reference. When they cannot be written (the disk is
        full, the folder read-only) the run pauses with the reason and holds them: continuing
        writes them, so nothing is lost."""
        from analysis.frames import FramesError, write_frames

        folder = getattr(self.log, "path", None)
        if folder is None or frames is None or len(frames) == 0:
            return None
        written: dict = {}

        # [daemons.camera] record_crop / record_compress: how much of each frame is kept (the
        # config's defaults also without a config: the bootstrap's engine has none)
        from hw_daemons.config import Camera

        crop = int(self.config.get("daemons.camera.record_crop", Camera.record_crop))
        compress = bool(self.config.get("daemons.camera.record_compress", Camera.record_compress))
        # the square around the sensor where the image classifier in use says it is (its
        # ImageConfig.centre, e.g. train-image --centre), else the frame's centre; the
        # reference records the crop's origin, so training reads the right pixels either way
        centre = getattr(getattr(self.image_model, "config", None), "centre", None)

        def write() -> None:
            written["ref"] = write_frames(folder, frames.frames, frames.t_mono, seal=seal,
                                          crop=crop, centre=centre, compress=compress)
        try:
            write()
        except FramesError as exc:
            self.control.pause(run, "log", f"{exc}; the frames are held (r writes them)", retry=write)
        return written.get("ref")

    def close(self) -> None:
        """Close the log (if it has ``close``) and let go of the classifiers; the rig and its
        control are the caller's."""
        self.experiments.detach()
        # The session's parts refer to each other (callbacks), so only the cycle collector frees
        # them, which a long-lived process runs rarely: a closed session kept its classifier
        # (~20 MB) until then, one more per session (docs/reliability.md "Soak").
        self.model = self.image_model = None
        close = getattr(self.log, "close", None)
        if close:
            close()


def _session_record(log) -> dict:
    """The session's first record (cloth, operator, config), or ``{}``."""
    return next((r for r in getattr(log, "records", []) if r.get("type") == "session"), {})


def config_dict(config) -> dict:
    """The config as a plain dict for the session record (a ``Config``, a mapping or None)."""
    to_dict = getattr(config, "to_dict", None)
    return to_dict() if to_dict else dict(config or {})
