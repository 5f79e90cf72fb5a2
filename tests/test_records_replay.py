"""The committed flights of the deterministic planners are what today's code flies, to the bit.

A change to a planner that moves its flights (a tie broken the other way, a cost summed in another
order) leaves every record it made stale; the tables built on them would then describe a policy
the package no longer flies. Each test re-flies the first episodes of one family of records from
their seeded starts and compares them (to the last bits the metric's own summation leaves). Fix a failure by flying the records again with
their script (named in each test), not by loosening the test."""

import json
from pathlib import Path

import pytest

from etnapatrol import PatrolEnv
from etnapatrol.measures.evaluation import evaluate_policy

ROOT = Path(__file__).resolve().parents[1]
UNSEEN = str(ROOT / "results" / "general" / "unseen")


def _replay(policy, map_name, record, n):
    env = PatrolEnv(map=map_name, obs="position", relevance="interest", max_steps=300)
    flown = evaluate_policy(policy, env, n_episodes=n, seed=0, batched=False).to_dict()["episodes"]
    for metric in ("weighted_idleness", "kappa", "t_eff"):
        # the same flight gives the same figures up to the metric's own summation (its last bits
        # follow the arrays' memory alignment); another flight differs by 1e-6 or more
        assert flown[metric] == pytest.approx(record["episodes"][metric][:n], rel=1e-12, abs=0), metric


@pytest.mark.parametrize("map_name,horizon", [("etna", 100), ("unseen", 300)])
def test_rollout_table_records_replay(map_name, horizon):
    # scripts/rollout_table.py --measure
    from etnapatrol.classical.rollout import RolloutPlanner

    record = json.loads((ROOT / "results" / "rollout" / f"{map_name}_rollout{horizon}.json").read_text())
    _replay(RolloutPlanner(horizon=horizon), UNSEEN if map_name == "unseen" else map_name, record, 2)


def test_three_hand_bases_control_replays():
    # scripts/scorer_table.py --multi (the goal table's "hand 3-base rollout")
    from etnapatrol.classical.rollout import MultiBaseRollout, RolloutPlanner

    record = json.loads((ROOT / "results" / "rollout" / "etna_multi-hand.json").read_text())
    assert record["exponents"] == [1.0, 0.5, 2.0]
    _replay(MultiBaseRollout([RolloutPlanner(exponent=e) for e in record["exponents"]]), "etna", record, 2)


def test_patrol_baselines_rollout_replays():
    # scripts/patrol_baselines.py (the goal table's classical rows): the rollout reads no reward,
    # so the patrol law's file flies as the plain env does
    from etnapatrol.classical.rollout import RolloutPlanner

    record = json.loads((ROOT / "results" / "patrol" / "baselines_alps.json").read_text())["rollout"]
    _replay(RolloutPlanner(), "alps", record, 2)


@pytest.mark.parametrize("kind,n", [("rollout", 3), ("multi", 1)])
def test_learned_planner_rollout_records_replay(kind, n):
    # scripts/scorer_table.py --measure / --multi: the rollout over the learned planner (and the
    # hand one), seed 0 on Etna, its first episodes (about 4 s each; the first tie that the
    # summation order of 5211f21 moved is in the third episode of the plain rollout's record)
    from etnapatrol.classical.rollout import MultiBaseRollout, RolloutPlanner
    from etnapatrol.classical.scored import ScoredRollout

    record = json.loads((ROOT / "results" / "scorer" / f"etna_etna_{kind}_seed0.json").read_text())
    learned = ScoredRollout(record["coefficients"])
    _replay(learned if kind == "rollout" else MultiBaseRollout([learned, RolloutPlanner()]), "etna", record, n)


def test_ensemble_record_replays():
    # scripts/scorer_table.py --ensemble (the goal table's learned row): the rollout over the five
    # learned planners and the hand one, flown through the NumPy loops when recorded and through
    # the compiled kernels now; its first episode on the unseen map (about 10 s)
    from etnapatrol.classical.rollout import MultiBaseRollout, RolloutPlanner
    from etnapatrol.classical.scored import ScoredRollout

    record = json.loads((ROOT / "results" / "scorer" / "unseen_pooled_ensemble_set0.json").read_text())
    assert len(record["coefficients"]) == 5
    policy = MultiBaseRollout([ScoredRollout(c) for c in record["coefficients"]] + [RolloutPlanner()])
    _replay(policy, UNSEEN, record, 1)


def test_a_committed_policy_search_is_what_the_search_finds():
    # scripts/scorer_table.py --measure: the search of Etna's seed 0 again (about 20 s), the
    # same coefficients to the bit; its training figure up to the summation order of its flights
    # (a BLAS dot when it was searched, cell by cell in index order since)
    from etnapatrol.runs.policy_search import SearchResult, search_coefficients

    committed = SearchResult.load(ROOT / "results" / "scorer" / "search" / "etna_seed0.json")
    found = search_coefficients(["etna"], seed=committed.seed, n_starts=committed.n_starts,
                                generations=committed.generations)
    assert found.coefficients == committed.coefficients
    assert found.evaluations == committed.evaluations
    assert found.training_wi == pytest.approx(committed.training_wi, rel=1e-12)
