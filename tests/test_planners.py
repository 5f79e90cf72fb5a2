"""The relevance-first planners (etnapatrol.classical.planners): hand-computed flights, legality, speed."""

import time

import numpy as np
import pytest

from etnapatrol import PatrolEnv, PatrolMap
from etnapatrol.classical import BASELINES, make_baseline
from etnapatrol.classical.planners import RelevanceFirstPlanner, RevisitAwarePlanner
from etnapatrol.measures.evaluation import evaluate_policy

# the five-cell corridor (R_abs0 = 10, 200, 50, 255, 100; w = R_abs0 / 255), flown from its west end
from corridor import CORRIDOR, fly


def test_planner_follows_relevance_over_distance_squared():
    # From 0: R_abs0 / d^2 = 200/1, 50/4, 255/9, 100/16 -> cell 1. From 1: 50/1, 255/4, 100/9 -> cell 3
    # (through 2). From 3: cell 4, the last unvisited. Covered: from 4, 255/1 beats 50/4, 200/9, 10/16
    # -> 3; from 3, 100/1 beats 200/4, 50/1, 10/9 -> 4; and so on: the back-and-forth the static
    # R_abs0 invites.
    env = PatrolEnv(map=CORRIDOR, obs="position", start="takeoff")
    assert fly(RelevanceFirstPlanner(), env, 8) == [0, 1, 2, 3, 4, 3, 4, 3, 4]


def test_planner_exponent_changes_the_choice():
    # Exponent 0: relevance alone, so from 0 the unvisited cell of highest R_abs0, 255 at cell 3.
    env = PatrolEnv(map=CORRIDOR, obs="position", start="takeoff")
    assert fly(RelevanceFirstPlanner(exponent=0), env, 4) == [0, 1, 2, 3, 4]  # then 4, the last unvisited
    with pytest.raises(ValueError, match="exponent"):
        RelevanceFirstPlanner(exponent=-1)


def test_revisit_planner_goes_where_relevance_recovered():
    # Covered at step 4 on cell 4. R = S * R_abs with S = 0.05 * (t - last visit), R_abs = 0.8 R_abs0
    # after one visit. At t = 4: R/d^2 = cell 3: 0.05*204/1 = 10.2, cell 1: 0.15*160/9 = 2.7,
    # cell 2: 0.1*40/4 = 1, cell 0: 0.2*8/16 = 0.1 -> 3. At t = 5 on 3: cell 1: 0.2*160/4 = 8,
    # cell 2: 0.15*40/1 = 6, cell 4: 0.05*80/1 = 4, cell 0: 0.25*8/9 -> 1, through 2.
    env = PatrolEnv(map=CORRIDOR, obs="position", start="takeoff")
    assert fly(RevisitAwarePlanner(), env, 7) == [0, 1, 2, 3, 4, 3, 2, 1]


def test_revisit_planner_keeps_patrolling_once_interest_is_spent():
    # Five visits empty a cell (visit_decay 0.2): on two cells R_abs is soon 0 everywhere.
    two = PatrolMap.from_arrays(np.ones((1, 2), bool), np.array([[100.0, 200.0]]), name="two", takeoff=(0, 0))
    env = PatrolEnv(map=two, obs="position", start="takeoff", max_steps=40)
    res = evaluate_policy(RevisitAwarePlanner(), env, n_episodes=1)
    assert res.metrics["illegal_moves"][0] == 0 and res.visit_counts[0].min() >= 19


TWO_PARTS = np.array([[1, 1, 0, 0, 1],
                      [1, 1, 0, 0, 1],
                      [0, 0, 0, 0, 1]], bool)


@pytest.mark.parametrize("name", ["planner", "planner-revisit"])
@pytest.mark.parametrize("takeoff", [(0, 0), (0, 4)])
def test_planners_stay_in_their_part_of_a_split_area_and_fly_legally(name, takeoff):
    """Each part in turn as the map's main area (the take-off cell's; maps.py makes the other
    part transit cells, never a start): the planners cover their part, never leave it, and make
    no illegal move."""
    from etnapatrol.problem.maps import MapWarning

    with pytest.warns(MapWarning, match="2 areas"):
        patrol_map = PatrolMap.from_arrays(TWO_PARTS, np.where(TWO_PARTS, np.arange(15).reshape(3, 5) * 15.0 + 30, 0),
                                           takeoff=takeoff)
    env = PatrolEnv(map=patrol_map, obs="position", max_steps=60)
    res = evaluate_policy(make_baseline(name), env, n_episodes=8, seed=0)
    assert (res.metrics["illegal_moves"] == 0).all()
    left = np.zeros_like(TWO_PARTS)
    left[:2, :2] = True
    part = left if takeoff == (0, 0) else TWO_PARTS & ~left
    for paths, visits in zip(res.paths, res.visit_counts):
        assert part[tuple(paths[0])]               # every start in the take-off cell's part
        assert (visits[~part] == 0).all()          # never left its part
        assert (visits[part] > 0).all()            # and covered all of it


def test_planners_are_registered_baselines():
    assert {"planner", "planner-revisit"} <= set(BASELINES)
    assert make_baseline("planner", exponent=1).exponent == 1.0


@pytest.mark.parametrize("name", ["planner", "planner-revisit"])
def test_a_300_move_etna_episode_takes_well_under_a_second(name):
    env = PatrolEnv(map="etna", obs="position")
    evaluate_policy(make_baseline(name), env, n_episodes=1)  # routing table and kernels warm
    start = time.perf_counter()
    res = evaluate_policy(make_baseline(name), env, n_episodes=3, seed=1)
    assert (time.perf_counter() - start) / 3 < 0.25
    assert (res.metrics["kappa"] == 1.0).all()
