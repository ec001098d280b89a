"""Daemon heartbeats and telling alive, stale and gone apart."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from .streams import HEARTBEAT_PREFIX, StreamMessage

PERIOD_S = 0.5       # 2 Hz: above the 1 Hz the lab asked for, cheap on the wire
MAX_PERIOD_S = 30.0  # a heartbeat claiming a longer period is taken as malformed
STALE_AFTER = 3      # periods without a heartbeat before "stale"
GONE_AFTER = 10      # ... and before "gone"

ALIVE, STALE, GONE = "alive", "stale", "gone"


def topic_for(daemon: str) -> str:
    return HEARTBEAT_PREFIX + daemon


@dataclass
class DaemonHealth:
    """What a client knows of one daemon from its heartbeats."""

    daemon: str
    last_seen: float | None = None         # the client's monotonic clock at receipt
    status: dict = field(default_factory=dict)
    period_s: float = PERIOD_S

    def liveness(self, now: float | None = None) -> str:
        if self.last_seen is None:
            return GONE
        age = (time.monotonic() if now is None else now) - self.last_seen
        if age < STALE_AFTER * self.period_s:
            return ALIVE
        if age < GONE_AFTER * self.period_s:
            return STALE
        return GONE

    def age(self, now: float | None = None) -> float | None:
        if self.last_seen is None:
            return None
        return (time.monotonic() if now is None else now) - self.last_seen


class Liveness:
    """Track heartbeats of a set of daemons.

    Heartbeats are judged by when *this* side received them (the client's
    clock): a daemon's own clock may be simulated and run fast.
    """

    def __init__(self, daemons):
        self.daemons = {name: DaemonHealth(name) for name in daemons}
        self.malformed = 0                 # heartbeats with a period that is no period (counted, then default)
        self.last_error: str | None = None

    def observe(self, msg: StreamMessage, now: float | None = None) -> DaemonHealth | None:
        if not msg.topic.startswith(HEARTBEAT_PREFIX):
            return None
        name = msg.topic[len(HEARTBEAT_PREFIX):]
        h = self.daemons.setdefault(name, DaemonHealth(name))
        h.last_seen = time.monotonic() if now is None else now
        h.status = dict(msg.fields)
        h.period_s = self._period(name, msg.fields.get("period_s"))
        return h

    def _period(self, name: str, value) -> float:
        if value is None:
            return PERIOD_S
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) \
            and math.isfinite(value) and 0 < value <= MAX_PERIOD_S
        if ok:
            return float(value)
        self.malformed += 1
        self.last_error = (f"heartbeat of {name}: period_s = {value!r:.40} is not a period"
                           f" in (0, {MAX_PERIOD_S:g}] s; taken as {PERIOD_S} s")
        return PERIOD_S

    def state(self, name: str, now: float | None = None) -> str:
        h = self.daemons.get(name)
        return h.liveness(now) if h else GONE

    def table(self, now: float | None = None) -> list[dict]:
        """One row per daemon: liveness, age and the heartbeat's fields."""
        rows = []
        for name, h in sorted(self.daemons.items()):
            age = h.age(now)
            rows.append({"daemon": name, "liveness": h.liveness(now),
                         "age_s": None if age is None else round(age, 2), **h.status})
        return rows
