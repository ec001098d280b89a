"""Run control: one busy flag, cancel tokens passed into rig calls, typed events."""

from __future__ import annotations

import dataclasses
import threading

import pytest

from station import events, messages
from station.engine import Engine
from station.policies import FEEDBACK_TACTILE
from station.run_control import EngineBusy
from tests.test_engine_fakes import FakeModel, FakeRig


def test_each_engines_stop_cuts_its_own_wait_short_with_two_engines_on_one_rig(tmp_path):
    # the station makes a bootstrap engine and then the session's on the same rig: a token
    # injected into the rig by the last engine would leave the first one's waits uncut
    rig = FakeRig(step_delay=2.0)            # a recording waits 8 s
    first = Engine.create(tmp_path, rig, cloth="gray_towel", model=FakeModel(), session_id="a")
    Engine.create(tmp_path, FakeRig(), cloth="gray_towel", session_id="b")
    second = Engine(rig, first.log, model=FakeModel())   # a later engine on the same rig
    outcome = {}

    def collect():
        try:
            first.collection.collect_episode(1)
        except Exception as exc:
            outcome["error"] = exc
    worker = threading.Thread(target=collect)
    rig.step_delay = 0.0
    first.collection.collect_episode(1)      # quick one: the rig works
    rig.step_delay = 2.0
    worker.start()
    while not any(c.startswith("record") for c in rig.calls[-3:]):
        worker.join(0.01)
    first.control.emergency_stop("hand in the workspace")
    worker.join(3.0)
    assert not worker.is_alive(), "the recording was not cut short"
    assert type(outcome["error"]).__name__ == "RigInterrupted"
    assert second.control.state == "idle"    # the other engine's run control is untouched
    second.close()
    first.close()


def test_a_claim_from_another_thread_is_refused_while_a_run_holds_the_robot(tmp_path):
    rig = FakeRig(step_delay=0.05)
    eng = Engine.create(tmp_path, rig, cloth="gray_towel", model=FakeModel())
    worker = threading.Thread(target=lambda: eng.collection.collect_episode(2))
    worker.start()
    while not eng.control.busy:
        worker.join(0.005)
    with pytest.raises(EngineBusy, match="busy"):
        eng.experiments.start_experiment(1, methods=[FEEDBACK_TACTILE], trials_per_method=1)
        eng.experiments.begin_trial()
    worker.join(5)
    assert not eng.control.busy and eng.state == "idle"
    eng.close()


def test_rig_calls_get_the_runs_token_and_the_rig_keeps_none(tmp_path):
    seen = []

    class Watching(FakeRig):
        def move(self, dx, dy, dz, cancel=None):
            seen.append(cancel)
            super().move(dx, dy, dz, cancel)
    rig = Watching()
    eng = Engine.create(tmp_path, rig, cloth="gray_towel", model=FakeModel())
    eng.collection.collect_episode(1)
    eng.collection.collect_episode(2)
    assert len(seen) == 6 and all(isinstance(t, threading.Event) for t in seen)
    assert seen[0] is seen[2] and seen[0] is not seen[3]   # one token per run
    assert not hasattr(rig, "cancel")
    eng.close()


def test_every_event_is_a_frozen_dataclass_with_its_own_textual_message():
    kinds = [c for c in vars(events).values()
             if isinstance(c, type) and issubclass(c, events.EngineEvent) and c is not events.EngineEvent]
    assert len(kinds) >= 14
    for kind in kinds:
        assert dataclasses.is_dataclass(kind) and kind.__dataclass_params__.frozen, kind
        message = messages.MESSAGE_OF[kind]
        assert message.__name__ == kind.__name__ and not message.bubble
        assert message.handler_name.startswith("on_") and "engine" not in message.handler_name
