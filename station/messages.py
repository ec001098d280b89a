"""The engine's events as Textual messages: one ``Message`` class per event class.

The app posts each event (from the engine's thread; posting is thread-safe
and never blocks the robot) to itself and to every pane as the message of
its kind; a widget handles the kinds it shows with ``on_<kind>`` (e.g.
``on_trial_started``) and ignores the rest. ``message.event`` is the frozen
event from ``station.events``. The messages do not bubble: each widget gets
its own.
"""

from __future__ import annotations

from textual.message import Message

from station import events


class EngineMessage(Message, bubble=False):
    """Carries one engine event to a widget on the UI thread."""

    event: events.EngineEvent

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(bubble=False, **kwargs)   # each widget gets its own copy

    def __init__(self, event: events.EngineEvent) -> None:
        super().__init__()
        self.event = event


class Step(EngineMessage):
    event: events.Step


class Paused(EngineMessage):
    event: events.Paused


class Resumed(EngineMessage):
    event: events.Resumed


class EmergencyStop(EngineMessage):
    event: events.EmergencyStop


class StopReleased(EngineMessage):
    event: events.StopReleased


class Progress(EngineMessage):
    event: events.Progress


class EpisodeRecorded(EngineMessage):
    event: events.EpisodeRecorded


class EpisodeUpdated(EngineMessage):
    event: events.EpisodeUpdated


class ExperimentStarted(EngineMessage):
    event: events.ExperimentStarted


class TrialStarted(EngineMessage):
    event: events.TrialStarted


class AttemptMade(EngineMessage):
    event: events.AttemptMade


class TrialFinished(EngineMessage):
    event: events.TrialFinished


class TrialAborted(EngineMessage):
    event: events.TrialAborted


class TrialInterrupted(EngineMessage):
    event: events.TrialInterrupted


class OutcomeRecorded(EngineMessage):
    event: events.OutcomeRecorded


class ExperimentEnded(EngineMessage):
    event: events.ExperimentEnded


#: The message class of each event class.
MESSAGE_OF: dict[type, type[EngineMessage]] = {
    getattr(events, cls.__name__): cls for cls in EngineMessage.__subclasses__()}


def message_for(event: events.EngineEvent) -> EngineMessage:
    """The Textual message carrying ``event``."""
    return MESSAGE_OF[type(event)](event)
