"""Permuted-block schedule: balanced per block, reproducible from the seed."""

from collections import Counter

import pytest

from station.policies import TACTILE_METHODS
from analysis.schedule import TrialSchedule


def test_each_block_is_one_shuffled_copy_of_the_methods():
    s = TrialSchedule(TACTILE_METHODS, 10, seed=3)
    assert len(s) == 30
    for block in range(10):
        slots = [x for x in s if x.block == block]
        assert sorted(x.method for x in slots) == sorted(TACTILE_METHODS)
        assert [x.index for x in slots] == list(range(3 * block, 3 * block + 3))
    assert Counter(x.method for x in s) == {m: 10 for m in TACTILE_METHODS}


def test_same_seed_same_order_other_seed_other_order():
    a = [x.method for x in TrialSchedule(TACTILE_METHODS, 10, seed=7)]
    b = [x.method for x in TrialSchedule(TACTILE_METHODS, 10, seed=7)]
    c = [x.method for x in TrialSchedule(TACTILE_METHODS, 10, seed=8)]
    assert a == b and a != c
    assert TrialSchedule(TACTILE_METHODS, 10, 7).trial_seed(4) == TrialSchedule(TACTILE_METHODS, 10, 7).trial_seed(4)


def test_order_is_not_always_the_configured_order():
    orders = {tuple(x.method for x in TrialSchedule(TACTILE_METHODS, 1, seed=s)) for s in range(20)}
    assert len(orders) > 3


@pytest.mark.parametrize("methods,n", [((), 10), (("A", "A"), 2), (("A",), 0)])
def test_bad_schedules_are_refused(methods, n):
    with pytest.raises(ValueError):
        TrialSchedule(methods, n, seed=0)
