"""Who may move the robot now: one busy flag, the pause, the emergency stop, cancel tokens.

Every robot-moving call claims the robot first (``running``); a second claim
while one holds raises ``EngineBusy`` — there is no other busy flag, the UI
reads this one. Each claim is a ``Run`` with a fresh cancel token
(``run.cancel``, a ``threading.Event``) that the grasp steps pass into every
rig call: ``cancel()`` (abort a trial, stop a batch) and ``emergency_stop()``
set it from any thread, and the waiting rig call ends with ``RigInterrupted``.

A run pauses (``pause``) when a daemon stops answering or the session log
cannot be written: its next step waits (``hold``) and nothing moves until
the operator continues (``continue_run``, which first lets the log write what
it holds) or stops. The emergency stop latches until ``clear_stop``,
which recovers the arm.

One ``RunControl`` serves every engine on a rig (the bootstrap's and the
session's), so the station's E-STOP reaches whatever runs.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from typing import Callable, Iterator

from station.events import EmergencyStop, EngineEvent, Paused, Resumed, StopReleased, Subscribers
from station.rig import Rig, RigInterrupted, RigUnavailable


class EngineError(Exception):
    """A request the engine cannot carry out now; the message says why."""


class EngineBusy(EngineError):
    """Another robot-moving call is already running."""


class EngineStopped(EngineError):
    """The emergency stop is engaged; the operator releases it first."""


class Run:
    """One claim of the robot: its cancel token, and why it was cut short."""

    def __init__(self, what: str):
        self.what = what
        self.cancel = threading.Event()
        self.reason: str | None = None
        self.owner = threading.get_ident()   # nested claims from this thread join this run

    def cut_short(self, reason: str) -> None:
        self.reason = self.reason or reason
        self.cancel.set()

    def check(self) -> None:
        """Raise ``RigInterrupted`` (with the reason) when the run was cut short."""
        if self.cancel.is_set():
            raise RigInterrupted(self.reason or f"{self.what} interrupted")


class RunControl:
    """The robot's busy flag, pause and emergency stop (see the module docstring).

    Parameters
    ----------
    rig : Rig
        ``stop()`` and ``recover()`` are called on it.

    ``subscribe(callback)`` gets the robot's events: ``Paused``, ``Resumed``,
    ``EmergencyStop``, ``StopReleased`` (the session's own events come from
    ``Engine.subscribe``).
    """

    def __init__(self, rig: Rig):
        self.rig = rig
        self.subscribers = Subscribers()
        self._lock = threading.Lock()
        self._run: Run | None = None
        self._stopped: str | None = None
        self._paused: tuple[str, str] | None = None
        self._retry: Callable[[], object] | None = None   # what continuing does first
        self._continue = threading.Event()
        self._on_stop: list[Callable[[str], None]] = []
        #: Set when the station is going away (a signal: its name): cut-short and
        #: waiting trials are then logged as interrupted, not aborted.
        self.exiting: str | None = None

    def subscribe(self, callback: Callable[[EngineEvent], None]) -> Callable[[], None]:
        """Call ``callback(event)`` for every robot event (in the emitting thread); returns
        the function that unsubscribes it."""
        return self.subscribers.add(callback)

    def on_emergency_stop(self, callback: Callable[[str], None]) -> Callable[[], None]:
        """Call ``callback(reason)`` after every emergency stop (e.g. to abort a waiting trial);
        returns the function that takes it off again."""
        self._on_stop.append(callback)
        return lambda: callback in self._on_stop and self._on_stop.remove(callback)

    def _emit(self, event: EngineEvent) -> None:
        self.subscribers.emit(event)

    # ------------------------------------------------------------ state

    @property
    def busy(self) -> bool:
        return self._run is not None

    @property
    def stopped(self) -> bool:
        return self._stopped is not None

    @property
    def stop_reason(self) -> str | None:
        return self._stopped

    @property
    def paused(self) -> bool:
        return self._paused is not None

    @property
    def pause_source(self) -> str | None:
        """The daemon that stopped answering, ``"log"``, or ``None``."""
        return None if self._paused is None else self._paused[0]

    @property
    def pause_reason(self) -> str | None:
        """Why the run is paused (``source: message``), or ``None``."""
        return None if self._paused is None else f"{self._paused[0]}: {self._paused[1]}"

    @property
    def state(self) -> str:
        """``"stopped"``, ``"paused"``, ``"busy"`` or ``"idle"``."""
        if self._stopped:
            return "stopped"
        if self._paused:
            return "paused"
        return "busy" if self._run is not None else "idle"

    # ------------------------------------------------------------ claims

    def claim(self, what: str, *, stopped_ok: bool = False) -> Run:
        """Claim the robot for ``what``; release it with ``release(run)``.

        A claim made by the thread that holds the current run joins it (a
        batch's episodes run inside the batch's claim). Raises
        ``EngineStopped`` while the emergency stop is engaged (unless
        ``stopped_ok``: releasing the stop) and ``EngineBusy`` while another
        run holds the robot.
        """
        with self._lock:
            if self._stopped and not stopped_ok:
                raise EngineStopped(f"the emergency stop is engaged ({self._stopped}): "
                                    "check the robot, then release the stop")
            if self._run is not None:
                if self._run.owner == threading.get_ident():
                    return self._run
                raise EngineBusy(f"the robot is busy ({self._run.what})")
            self._run = Run(what)
            return self._run

    def hand_over(self, run: Run) -> None:
        """The run continues in the calling thread (a claim made on the UI thread, run by a worker)."""
        run.owner = threading.get_ident()

    def release(self, run: Run) -> None:
        with self._lock:
            if self._run is run:
                self._run = None

    @contextmanager
    def running(self, what: str) -> Iterator[Run]:
        """``with control.running("trial") as run:`` claims, and releases unless the run was joined."""
        before = self._run
        run = self.claim(what)
        try:
            yield run
        finally:
            if run is not before:
                self.release(run)

    def wait_idle(self, timeout: float) -> bool:
        """Wait until no run holds the robot (a cut-short run has logged its end); False after ``timeout``."""
        deadline = time.monotonic() + timeout
        while self._run is not None:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)
        return True

    def cancel(self, reason: str) -> bool:
        """Cut the current run short (abort, stop a batch); False when nothing runs."""
        run = self._run
        if run is None:
            return False
        run.cut_short(reason)
        return True

    # ------------------------------------------------------------ pause

    def with_pause(self, run: Run, fn: Callable):
        """Run ``fn``; when a daemon stops answering, pause until continued and do it again."""
        while True:
            try:
                return fn()
            except RigUnavailable as exc:
                self.pause(run, exc.daemon, exc.message)

    def pause(self, run: Run | None, source: str, reason: str,
              retry: Callable[[], object] | None = None) -> None:
        """Pause: ``Paused`` is emitted and the run's next step waits until ``continue_run``.

        With ``run`` (the robot's worker, e.g. a daemon that stopped
        answering) this blocks until then, or raises ``RigInterrupted`` when
        the run is cut short. Without one it returns at once (e.g. the session
        log could not be written during a label on the UI thread). ``retry``
        is what continuing does first (the log writes the records it holds);
        while it fails the pause stays, with its new reason.
        """
        self._paused = (source, reason)
        if retry is not None:
            self._retry = retry
        self._continue.clear()
        self._emit(Paused(source, reason))
        if run is not None:
            self.hold(run)

    def hold(self, run: Run) -> None:
        """Wait while the run is paused (nothing moves); ``RigInterrupted`` when it is cut short."""
        while self._paused is not None:
            if self._continue.wait(0.05):
                return
            if run.cancel.is_set():
                if self._retry is None:   # a daemon's pause ends with the run; the log's stays
                    self._paused = None
                run.check()

    def continue_run(self) -> None:
        """The operator fixed the cause: the retry (if any) runs, then the waiting run goes on
        (a step cut short by a daemon that stopped answering is redone from the start pose)."""
        retry, paused = self._retry, self._paused
        if retry is not None:
            try:
                retry()
            except Exception as exc:   # still failing: stay paused, say why now
                source = paused[0] if paused else "log"
                self._paused = (source, str(exc))
                self._emit(Paused(source, str(exc)))
                return
        self._retry = None
        self._paused = None
        self._continue.set()
        if paused is not None:
            self._emit(Resumed())

    # ------------------------------------------------------------ emergency stop

    def emergency_stop(self, reason: str = "operator") -> None:
        """Stop the arm and open the gripper now, cut the running call short. Any thread.

        Nothing moves again until ``clear_stop()``. Raises what ``rig.stop()``
        raises (a device that did not confirm) after latching the stop.
        """
        self._stopped = reason or "operator"
        run = self._run
        if run is not None:
            run.cut_short(f"emergency stop: {self._stopped}")
        try:
            self.rig.stop()
        finally:
            self._emit(EmergencyStop(self._stopped))
            for callback in list(self._on_stop):
                callback(self._stopped)

    def found_stopped(self, reason: str) -> None:
        """The arm's stop was found latched (from before this station): engage the stop here
        too, so the operator checks the robot and releases it, instead of every motion being refused."""
        self._stopped = reason
        self._emit(EmergencyStop(reason))

    def clear_stop(self) -> None:
        """Release the emergency stop (the operator checked the robot): the arm may move again.

        Recovering the arm is a command (call it from the robot worker). If it
        fails (``RigUnavailable``/``RigRefused``), the stop stays engaged.
        """
        self.rig.recover()
        self._stopped = None
        self._emit(StopReleased())
