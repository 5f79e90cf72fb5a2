"""Metrics of thesis 4.3 (eqs. 4.5 to 4.7) and the idleness metrics, on hand-computed episodes."""

import numpy as np
import pytest

from etnapatrol import PatrolEnv, PatrolMap
from etnapatrol.metrics import metrics_from_visit_times

N, NE, E, SE, S, SW, W, NW = range(8)


def fly(grid, moves, interest=None, relevance="interest", takeoff=(0, 0)):
    m = PatrolMap.from_arrays(np.asarray(grid, bool), interest=interest, takeoff=takeoff)
    env = PatrolEnv(map=m, obs="position", start="takeoff", relevance=relevance, max_steps=len(moves))
    env.reset(seed=0)
    for a in moves:
        *_, info = env.step(a)
    return env.episode_metrics(), info


def test_homogeneous_2x2_square():
    metrics, info = fly([[1, 1], [1, 1]], [E, S, W])
    # visits: (0,0)@0, (0,1)@1, (1,1)@2, (1,0)@3; each cell once, mu = t_0
    assert metrics.kappa == 1.0 and metrics.coverage == 1.0  # kappa = m / N when homogeneous
    assert metrics.t_mean == pytest.approx((0 + 1 + 2 + 3) / 4)
    assert metrics.t_eff == pytest.approx(1.5)
    # idleness at t = 1, 2, 3: (0,0) 1+2+3, (0,1) 0+1+2, (1,1) 1+0+1, (1,0) 1+2+0
    assert metrics.avg_idleness == pytest.approx(14 / 12)
    assert metrics.worst_idleness == 3 and metrics.full_coverage_step == 3
    assert info["kappa"] == metrics.kappa and info["t_eff"] == pytest.approx(metrics.t_eff)


def test_non_homogeneous_weights():
    interest = [[255, 51], [102, 204]]
    metrics, _ = fly([[1, 1], [1, 1]], [E, W], interest=interest)
    # visits: (0,0)@0,2 ; (0,1)@1. kappa = (255 + 51) / 612 (eq. 4.5)
    assert metrics.kappa == pytest.approx(306 / 612)
    # mu(0,0) = (0 + 2) / 2 = 1 with weight 1; mu(0,1) = 1 with weight 51/255 (eq. 4.7)
    assert metrics.t_mean == pytest.approx((1 * 1 + 1 * 0.2) / 2)
    assert metrics.t_eff == pytest.approx(0.6 / 0.5)
    assert metrics.coverage == 0.5 and metrics.full_coverage_step == -1
    # homogeneous relevance on the same flight: kappa = m / N
    metrics, _ = fly([[1, 1], [1, 1]], [E, W], interest=interest, relevance="homogeneous")
    assert metrics.kappa == 0.5 and metrics.t_mean == pytest.approx(1.0)


def test_illegal_moves_are_no_visits():
    metrics, info = fly([[1, 1, 0]], [N, E, E, S])  # N off grid, E, E into a hole, S off grid
    assert metrics.illegal_moves == 3 and info["illegal_moves"] == 3
    assert metrics.coverage == 1.0
    # (0,0)@0 and (0,1)@2: mu = 0 and 2
    assert metrics.t_mean == pytest.approx(1.0)


def test_cell_visited_once_waits_from_the_episode_start():
    metrics, _ = fly([[1, 1, 1]], [E, E])
    # visits (0,0)@0, (0,1)@1, (0,2)@2: tau_0 = t_0 - 0
    assert metrics.t_mean == pytest.approx(1.0)
    assert metrics.worst_idleness == 2  # (0,0) has waited 2 moves at the end, (0,2) waited 2 first


def test_reference_implementation_by_hand():
    grid = np.ones((1, 3), bool)
    times = {(0, 0): [0, 4], (0, 1): [1, 3, 5], (0, 2): [2]}
    m = metrics_from_visit_times(times, np.full((1, 3), 255.0), grid, elapsed=6)
    # mu: (0,0) (0 + 4)/2 = 2; (0,1) (1 + 2 + 2)/3 = 5/3; (0,2) 2
    assert m.t_mean == pytest.approx((2 + 5 / 3 + 2) / 3)
    assert m.worst_idleness == 4  # (0,0) from 0 to 4, and (0,2) from 2 to the end at 6
    assert m.full_coverage_step == 2


def test_transit_cells_count_in_no_metric():
    grid = np.ones((1, 3), bool)
    transit = np.array([[False, True, False]])
    m = PatrolMap.from_arrays(grid, interest=[[255, 0, 255]], transit=transit, takeoff=(0, 0))
    env = PatrolEnv(map=m, obs="position", start="takeoff", max_steps=2)
    env.reset(seed=0)
    env.step(E)
    _, _, _, _, info = env.step(E)
    assert info["coverage"] == 1.0 and info["kappa"] == 1.0
    assert env.episode_metrics().t_mean == pytest.approx((0 + 2) / 2)
