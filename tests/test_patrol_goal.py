"""The README's goal table of issue 21 (scripts/patrol_goal.py) is what the records give, and its
verdicts say which figure misses and by how much."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPEC = importlib.util.spec_from_file_location("patrol_goal", ROOT / "scripts" / "patrol_goal.py")
patrol_goal = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(patrol_goal)


def _s(kappa, t_eff, wi):
    return {"kappa": {"mean": kappa}, "t_eff": {"mean": t_eff}, "weighted_idleness": {"mean": wi}}


CLASSICAL = {"tour": _s(1.0, 58.0, 141.0), "planner": _s(1.0, 34.0, 157.0), "greedy": _s(0.8, 20.0, 150.0)}


def test_the_committed_table_is_the_records():
    readme = (ROOT / "README.md").read_text()
    block = readme.split(patrol_goal.START, 1)[1].split(patrol_goal.END, 1)[0]
    assert block == "\n" + patrol_goal.render(), "run python scripts/patrol_goal.py --write"


def test_a_row_below_every_classical_figure_meets_the_goal():
    values = {"kappa": (0.99, 0.98, 1.0), "t_eff": (30.0, 29.0, 33.0), "weighted_idleness": (130.0, 128.0, 135.0)}
    assert patrol_goal._verdict(values, CLASSICAL) == "**met**"


def test_the_verdict_names_each_miss_against_the_right_policy():
    values = {"kappa": (0.9, 0.88, 0.92), "t_eff": (40.0, 39.0, 41.0), "weighted_idleness": (141.0, 139.0, 143.0)}
    verdict = patrol_goal._verdict(values, CLASSICAL)
    assert verdict.startswith("not met: kappa 0.050 short")
    assert "WI +0% against tour's 141.0" in verdict  # its interval reaches the tour's mean
    # greedy's T_eff 20 does not count: greedy does not reach kappa 0.95
    assert "T_eff +18% against planner's 34.0" in verdict
