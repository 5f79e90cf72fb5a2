"""Metrics of thesis 4.3 (eqs. 4.5 to 4.7) and the idleness metrics, on hand-computed episodes."""

import numpy as np
import pytest

from etnapatrol import PatrolEnv, PatrolMap
from etnapatrol.problem.metrics import metrics_from_visit_times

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


@pytest.mark.parametrize("revisit, lower", [(15, True), (19, True), (21, False), (250, False)])
def test_a_revisit_lowers_t_eff_only_before_twice_the_first_visit(revisit, lower):
    # docs/planners.md (the front of T_eff against the weighted idleness): a cell's term is L / n
    # (its last visit over its visits), so a second visit at t lowers it from L only if
    # t / 2 < L, here t < 20; a late revisit of a cell covered early raises T_eff, while it lowers
    # the weighted idleness (the revisit ends a wait). The other cells are visited once, early.
    grid = np.ones((1, 3), bool)
    once = {(0, 0): [10], (0, 1): [1], (0, 2): [2]}
    twice = {**once, (0, 0): [10, revisit]}
    before = metrics_from_visit_times(once, np.full((1, 3), 255.0), grid, elapsed=300)
    after = metrics_from_visit_times(twice, np.full((1, 3), 255.0), grid, elapsed=300)
    assert (after.t_eff < before.t_eff) == lower
    assert after.avg_idleness < before.avg_idleness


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


# ---------------------------------------------------------------- stuck-proof measures (paths)
def _corridor_paths(cells, width=3):
    return np.array([[(0, c) for c in cells]])


def test_path_metrics_by_hand():
    from etnapatrol.problem.metrics import path_metrics

    interest = np.full((1, 3), 255.0)
    mask = np.ones((1, 3), bool)
    # an A-B loop 0-1-0-1-0 on a 3-cell corridor, T = 4 moves
    out = path_metrics(_corridor_paths([0, 1, 0, 1, 0]), interest, mask, stuck_min_moves=4)
    # idleness per move: (c0, c1, c2) = (1, 0, 4), (0, 1, 4), (1, 0, 4), (0, 1, 4): 5 a move;
    # cell 2 is never visited and is charged the horizon T = 4.
    assert out["weighted_idleness"][0] == pytest.approx(20 / (4 * 3))
    assert out["reversal_share"][0] == 1.0  # moves 2, 3, 4 each go back
    assert out["longest_loop"][0] == 4 and out["stuck_steps"][0] == 4
    assert path_metrics(_corridor_paths([0, 1, 0, 1, 0]), interest, mask)["stuck_steps"][0] == 0  # < 10
    # a sweep 0-1-2-1-0: one reversal in three moves after the first; weights follow R_abs0
    interest = np.array([[255.0, 0.0, 127.5]])
    out = path_metrics(_corridor_paths([0, 1, 2, 1, 0]), interest, mask, stuck_min_moves=4)
    # w = (1, 0, 0.5): idleness of c0, c2 per move: (1, 4), (2, 0), (3, 1), (0, 2) -> 1+2, 2, 3.5, 1
    assert out["weighted_idleness"][0] == pytest.approx((3 + 2 + 3.5 + 1) / (4 * 1.5))
    assert out["reversal_share"][0] == pytest.approx(1 / 3)
    assert out["longest_loop"][0] == 2  # 1-2-1: moves 2 and 3 stay on two cells


def test_a_stuck_drone_cannot_beat_a_tour_on_the_stuck_proof_measure():
    """Issue finding: a drone that always moves off the map scores a lower ("better") thesis T_eff
    than a closed tour; the weighted idleness ranks it last, and the path measures flag it."""
    from etnapatrol import PatrolEnv
    from etnapatrol.classical.baselines import TourPolicy
    from etnapatrol.measures.evaluation import evaluate_policy

    class AlwaysNorth:
        name = "always-north"

        def reset(self, env):
            pass

        def act(self, obs, env, action_mask=None):
            return 0

    env = PatrolEnv(map="etna", obs="position")
    stuck = evaluate_policy(AlwaysNorth(), env, n_episodes=20, seed=0).metrics
    tour = evaluate_policy(TourPolicy(), env, n_episodes=20, seed=0).metrics
    assert np.median(stuck["t_eff"]) < np.median(tour["t_eff"])  # the thesis' metric is fooled
    assert stuck["weighted_idleness"].min() > tour["weighted_idleness"].max()
    assert stuck["longest_loop"].max() >= 250 and tour["longest_loop"].max() <= 3
    assert tour["stuck_steps"].max() == 0 and stuck["stuck_steps"].mean() > 200
