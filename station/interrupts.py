"""Signals to the station take the E-STOP path.

SIGINT, SIGTERM and SIGHUP to ``singulate demo``, ``singulate station`` and
``singulate station --headless`` stop the arm and open the gripper (the
emergency stop), log the running or waiting trial as interrupted, and then
the station exits with 128 + the signal's number (130, 143, 129) after
restoring the terminal and stopping the daemons it started.

The signal handler itself only notes the signal and starts a thread that
does the work (``stop_the_robot`` and whatever the runner adds): a handler
runs between two bytecodes of the main thread, which may hold a lock the stop
needs. The main thread unwinds by itself: every rig wait ends when the
run's cancel token is set. Only a wait for typed input (``raising``) needs
the handler to raise ``Interrupted`` in it.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from contextlib import contextmanager
from typing import Callable, Iterator

#: The signals that stop the station.
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Interrupted(BaseException):
    """Raised in the main thread by a signal while it waits for typed input."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def exit_code(signum: int) -> int:
    """The shell's convention: 128 + the signal's number (SIGINT 130, SIGTERM 143, SIGHUP 129)."""
    return 128 + int(signum)


class Interrupts:
    """While installed (``with Interrupts(on_signal) as interrupts:``), the first of
    SIGINT/SIGTERM/SIGHUP calls ``on_signal(name)`` once, in a thread of its own.

    A signal while the stop is on its way is noted and ignored. Once the stop is
    done the station has ``exit_grace_s`` to exit by itself; if it has not (a UI
    whose terminal is gone — tmux kill-session, a dropped ssh — blocks forever
    writing to it), or when a later signal comes, the process is ended with the
    signal's exit code after the ``at_forced_exit`` callbacks (the demo stops its
    daemons). The session log loses nothing: every record is on disk when written.
    """

    #: Seconds from the finished stop to the forced exit (a normal exit takes well under one).
    EXIT_GRACE_S = 10.0

    def __init__(self, on_signal: Callable[[str], None] | None = None,
                 exit_grace_s: float = EXIT_GRACE_S):
        self.on_signal = on_signal
        self.exit_grace_s = exit_grace_s
        self.signum: int | None = None
        self.problem: str | None = None    # a device that did not confirm the stop
        self.done = threading.Event()     # on_signal has returned
        self._raising = False
        self._previous: dict[int, object] = {}
        self._last_words: list[Callable[[], None]] = []
        self._deadline: threading.Timer | None = None

    def at_forced_exit(self, fn: Callable[[], None]) -> None:
        """Call ``fn`` before a forced exit (what a ``finally`` would have done)."""
        self._last_words.append(fn)

    @property
    def received(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str | None:
        return None if self.signum is None else signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int | None:
        return None if self.signum is None else exit_code(self.signum)

    def __enter__(self) -> "Interrupts":
        if threading.current_thread() is threading.main_thread():
            for sig in SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        if self._deadline is not None:   # exited by itself in time
            self._deadline.cancel()
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()

    def _handler(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum
            threading.Thread(target=self._run, name=f"station-{self.name}", daemon=True).start()
        elif self.done.is_set():   # asked again after the stop: end now (in a thread: no locks here)
            threading.Thread(target=self._force_exit, name="station-exit", daemon=True).start()
        if self._raising:
            raise Interrupted(signum)

    def _run(self) -> None:
        try:
            if self.on_signal is not None:
                self.on_signal(self.name)
        finally:
            self.done.set()
            self._deadline = threading.Timer(self.exit_grace_s, self._force_exit)
            self._deadline.daemon = True
            self._deadline.start()

    def _force_exit(self) -> None:
        for fn in self._last_words:
            try:
                fn()
            except Exception:
                pass
        _say(f"singulate: stopped by {self.name}; the station did not exit by itself "
             f"(its terminal gone?): ending it")
        os._exit(self.exit_code)

    def report(self, who: str) -> int:
        """After a signal: wait for the stop, say in one line what happened; returns the exit code."""
        self.done.wait(10.0)
        what = (f"the stop was sent but not every device confirmed ({self.problem}): check the robot"
                if self.problem else "the arm was stopped and the gripper opened")
        _say(f"{who}: stopped by {self.name}: {what}; the session log has every record "
             "(a trial cut short is logged as interrupted)")
        return self.exit_code

    @contextmanager
    def raising(self) -> Iterator[None]:
        """A signal during the block also raises ``Interrupted`` in the main thread
        (a blocking ``input()``, which no cancel token can end)."""
        self._raising = True
        try:
            if self.signum is not None:
                raise Interrupted(self.signum)
            yield
        finally:
            self._raising = False


def _say(line: str) -> None:
    """One line to stderr, if there still is one: after SIGHUP the terminal may be gone (EIO)."""
    try:
        print(line, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        pass


def stop_the_robot(control, name: str, wait_s: float = 5.0) -> str | None:
    """The E-STOP path for a signal: stop the arm, open the gripper, let the cut-short
    run log its end (trials as interrupted). Returns why a device did not confirm, or None."""
    control.exiting = name
    problem = None
    try:
        control.emergency_stop(f"{name}: the station is stopping")
    except Exception as exc:   # latched anyway; the operator is told on the way out
        problem = str(exc)
    control.wait_idle(wait_s)
    return problem
