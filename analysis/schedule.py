"""The randomized, balanced order of methods in an experiment, and its make-ups.

Permuted blocks: block b is one shuffled copy of the method list, so after
every full block each method has run equally often (a slow drift over the
day — a towel wearing, the skin warming — hits every method alike). The order
is a pure function of (methods, trials_per_method, seed); the station seeds it
with the experiment's secret key (``analysis.allocation``), so nobody can work
it out from the log before the key is revealed at the experiment's end.

``Allocation`` is the schedule as it runs: a trial cut short (aborted, or
interrupted by a stop of the station) is **made up**, i.e. a slot with the same
method is put back at a later place drawn from the key, so every method still
reaches its n and the make-up's place tells nothing. Re-running the same
starts and ends through an ``Allocation`` gives the same sequence: that is how
``analysis.verify`` checks a revealed experiment, and how the station resumes one.
"""

from __future__ import annotations

import hashlib
import hmac
import random
from dataclasses import dataclass, replace
from typing import Any, Sequence


@dataclass(frozen=True)
class Slot:
    """One scheduled trial: its 0-based place, block, method and the trial it makes up."""

    index: int
    block: int
    method: str
    makeup_of: Any = None


def _seed_bytes(seed: int | bytes) -> bytes:
    return seed if isinstance(seed, (bytes, bytearray)) else str(int(seed)).encode()


class TrialSchedule:
    """Permuted-block schedule of methods.

    Parameters
    ----------
    methods : sequence of str
        The experiment's methods (order as configured; shuffled per block).
    trials_per_method : int
        Number of blocks.
    seed : int or bytes
        Seeds the shuffles (the experiment's key in the station); the same seed gives the
        same order.
    """

    def __init__(self, methods: Sequence[str], trials_per_method: int, seed: int | bytes):
        if not methods:
            raise ValueError("an experiment needs at least one method")
        if len(set(methods)) != len(methods):
            raise ValueError(f"methods repeat: {list(methods)}")
        if trials_per_method < 1:
            raise ValueError(f"trials_per_method must be >= 1, got {trials_per_method}")
        self.methods = tuple(methods)
        self.trials_per_method = int(trials_per_method)
        self.seed = seed if isinstance(seed, (bytes, bytearray)) else int(seed)
        rng = random.Random(b"schedule:" + _seed_bytes(seed))
        slots = []
        for block in range(self.trials_per_method):
            order = list(self.methods)
            rng.shuffle(order)
            for method in order:
                slots.append(Slot(len(slots), block, method))
        self._slots = tuple(slots)

    def __len__(self) -> int:
        return len(self._slots)

    def __getitem__(self, index: int) -> Slot:
        return self._slots[index]

    def __iter__(self):
        return iter(self._slots)

    def trial_seed(self, index: int) -> int:
        """Seed for the policy's own randomness in trial ``index`` (reproducible)."""
        return random.Random(f"trial:{self.seed}:{index}").getrandbits(32)


class Allocation:
    """The schedule as it runs: the slots in order, with the make-ups put in.

    ``slots[i]`` is the i-th trial's slot; ``next_index`` counts the trials started.
    """

    def __init__(self, schedule: TrialSchedule, key: int | bytes):
        self.schedule = schedule
        self._key = _seed_bytes(key)
        self.slots: list[Slot] = list(schedule)
        self.next_index = 0

    def __len__(self) -> int:
        return len(self.slots)

    @property
    def finished(self) -> bool:
        return self.next_index >= len(self.slots)

    @property
    def n_makeups(self) -> int:
        return sum(s.makeup_of is not None for s in self.slots)

    def take(self) -> Slot:
        """The next trial's slot (the trial begins)."""
        if self.finished:
            raise IndexError("the schedule is used up")
        slot = self.slots[self.next_index]
        self.next_index += 1
        return slot

    def make_up(self, index: int, trial_id: Any) -> Slot:
        """Trial ``index`` (0-based place; id ``trial_id``) was cut short: put a slot with its
        method back at a place after the trials started so far, drawn from the key."""
        slot = self.slots[index]
        free = len(self.slots) - self.next_index + 1          # places from next to the end
        draw = hmac.new(self._key, f"makeup|{trial_id}".encode(), hashlib.sha256).digest()
        at = self.next_index + int.from_bytes(draw[:8], "big") % free
        self.slots.insert(at, replace(slot, makeup_of=trial_id))
        self.slots = [replace(s, index=i) for i, s in enumerate(self.slots)]
        return self.slots[at]
