"""Two cells of the paper's Tables II/III the world was recalibrated for (issue 12), held cheaply.

One seed's bootstrap classifier (as ``bench/paper_comparison.py`` makes it) and
30 trials per cell: Random-Tactile on the gray towel for k = 2 and
Feedback-Tactile on the patterned cloth for k = 2 land inside the paper's 95 %
Wilson interval (n = 10); before the recalibration they did not (0.75-0.82
and 0.48-0.68 pooled over 3 seeds x 100 trials; here 0.77 and 0.50). The
trials' window decisions read two layers as three more often than as one, as
in the paper's Table I (the old world read them as one). The full comparison,
all ten tactile cells over 3 seeds x 100 trials, is the bench script
(docs/simulator.md).
"""

import pytest
from scipy.stats import binomtest

from analysis.session_state import fold_session
from station.bootstrap import ensure_model
from station.policies import FEEDBACK_TACTILE, RANDOM_TACTILE
from station.rig_sim import SimRig
from station.study import run_study

SEED, TRIALS = 0, 30
#: (cloth, k, method): the paper's successes out of 10
CELLS = {("gray_towel", 2, RANDOM_TACTILE): 4, ("patterned_cloth", 2, FEEDBACK_TACTILE): 1}


def paper_interval(successes: int) -> tuple[float, float]:
    ci = binomtest(successes, 10).proportion_ci(0.95, method="wilson")
    return ci.low, ci.high


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    root = tmp_path_factory.mktemp("paper_cells")
    model = ensure_model(SimRig(seed=SEED + 10_000), root / "logs", root / "models")[0]
    gray = run_study(model, target_ks=(2,), cloths=["gray_towel"], methods=[RANDOM_TACTILE],
                     trials_per_method=TRIALS, seed=SEED)
    patterned = run_study(model, target_ks=(2,), cloths=["patterned_cloth"],
                          methods=[FEEDBACK_TACTILE], trials_per_method=TRIALS, seed=SEED)
    return gray, patterned


def test_recalibrated_cells_land_in_the_papers_intervals(studies):
    rows = {(r.cloth, r.target_k, r.method): r for s in studies for r in s.table.rows}
    for cell, paper in CELLS.items():
        low, high = paper_interval(paper)
        row = rows[cell]
        assert row.n == TRIALS
        assert low <= row.successes / row.n <= high, (cell, row.successes, (low, high))


def test_two_layers_are_read_as_three_more_often_than_as_one(studies):
    gray = studies[0].records
    attempts = [a for t in fold_session(gray, gray[0]["session_id"]).trials for a in t.attempts]
    decided = [a["decision"] for a in attempts if a["sim_truth"]["layers_pinched"] == 2]
    assert len(decided) >= 15
    assert decided.count(3) > decided.count(1)
