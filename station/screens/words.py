"""Errors in the lab's words: what the operator sees instead of the code's own message."""

from __future__ import annotations

from station.rig import RigInterrupted, RigUnavailable
from station.run_control import EngineStopped


def operator_message(exc: BaseException) -> str:
    """One line for the operator: what happened and what to do, never a command name
    (``delta.close interrupted``) or a method of the code (``clear_stop()``)."""
    if isinstance(exc, EngineStopped):
        return "the emergency stop is engaged: check the robot, then press r to release it"
    if isinstance(exc, RigInterrupted):
        return "stopped before it finished (emergency stop or abort); nothing was lost"
    if isinstance(exc, RigUnavailable):
        return f"the {exc.daemon} daemon stopped answering: {exc.message}"
    text = str(exc) or type(exc).__name__
    return text[0].upper() + text[1:] if text else text
