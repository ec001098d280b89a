"""The randomized, balanced order of methods in an experiment.

Permuted blocks: block b is one shuffled copy of the method list, so after
every full block each method has run equally often. The order is a pure
function of (methods, trials_per_method, seed): a resumed session recomputes
it from the seed logged in the ``experiment`` record and skips the trials
already started.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Sequence


@dataclass(frozen=True)
class Slot:
    """One scheduled trial: its 0-based index, block and method."""

    index: int
    block: int
    method: str


class TrialSchedule:
    """Permuted-block schedule of methods.

    Parameters
    ----------
    methods : sequence of str
        The experiment's methods (order as configured; shuffled per block).
    trials_per_method : int
        Number of blocks.
    seed : int
        Seeds the shuffles; the same seed gives the same order.
    """

    def __init__(self, methods: Sequence[str], trials_per_method: int, seed: int):
        if not methods:
            raise ValueError("an experiment needs at least one method")
        if len(set(methods)) != len(methods):
            raise ValueError(f"methods repeat: {list(methods)}")
        if trials_per_method < 1:
            raise ValueError(f"trials_per_method must be >= 1, got {trials_per_method}")
        self.methods = tuple(methods)
        self.trials_per_method = int(trials_per_method)
        self.seed = int(seed)
        rng = random.Random(f"schedule:{self.seed}")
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
