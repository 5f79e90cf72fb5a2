"""Fleet figures of merit on a hand-computed two-drone case (issue 20)."""

import numpy as np
import pytest

from etnapatrol.fleet import FleetEnv
from etnapatrol.fleet.metrics import drone_path_metrics, fleet_metrics, joint_weighted_idleness, revisit_shares
from etnapatrol.problem.maps import PatrolMap
from etnapatrol.problem.metrics import path_metrics

# One row of four cells, interest 200, 100, 100, 200: weights w = R_abs0 / max = 1, .5, .5, 1.
INTEREST = np.array([[200.0, 100.0, 100.0, 200.0]])
ROW = PatrolMap.from_arrays(np.ones((1, 4), dtype=bool), INTEREST, name="row4", takeoff=(0, 0))
MASK = np.ones((1, 4), dtype=bool)
E, W = 2, 6
# Drone A: columns 0 -> 1 -> 0 -> 1; drone B: 3 -> 2 -> 1 -> 2 (three moves).
MOVES_A, MOVES_B = (E, W, E), (W, W, E)
PATHS = np.array([[[[0, 0], [0, 1], [0, 0], [0, 1]],
                   [[0, 3], [0, 2], [0, 1], [0, 2]]]])  # (1 episode, 2 drones, T + 1, 2)


def _fly():
    env = FleetEnv(ROW, n_drones=2, starts=[(0, 0), (0, 3)], max_steps=3, same_cell="allowed")
    env.reset(seed=0)
    cells = [env.drone_cells]
    for a, b in zip(MOVES_A, MOVES_B):
        env.step({"drone_0": a, "drone_1": b})
        cells.append(env.drone_cells)
    paths = np.array(cells).transpose(1, 0, 2)[None]
    d = env.dynamics
    return fleet_metrics(d.visit_log(), paths, INTEREST, MASK, d.drone_illegal_moves, d.drone_shared_steps,
                         stuck_min_moves=3), paths


def test_joint_visits_by_hand():
    # Joint visit times: col 0 {0, 2}, col 1 {1, 2, 3}, col 2 {1, 3}, col 3 {0}: every cell visited.
    # mu = t_last / n: 2/2 = 1, 3/3 = 1, 3/2 = 1.5, 0/1 = 0;
    # T_mean = (1 * 1 + 1 * .5 + 1.5 * .5 + 0 * 1) / 4 = 0.5625 = T_eff (kappa = 1).
    (fleet, drones), paths = _fly()
    assert np.array_equal(paths, PATHS)
    assert fleet["kappa"][0] == 1.0 and fleet["coverage"][0] == 1.0
    assert fleet["t_mean"][0] == pytest.approx(0.5625)
    assert fleet["t_eff"][0] == pytest.approx(0.5625)
    assert fleet["full_coverage_step"][0] == 1
    # worst wait: col 3, open from 0 to the end, 3 moves
    assert fleet["worst_idleness"][0] == 3.0


def test_joint_weighted_idleness_by_hand():
    # Idleness (moves since any drone was there; T = 3 before the first visit), weighted:
    # t=1: cols 1, 2 visited -> idle 1, 0, 0, 1 -> 1 + 0 + 0 + 1 = 2
    # t=2: cols 0, 1       -> idle 0, 0, 1, 2 -> 0 + 0 + .5 + 2 = 2.5
    # t=3: cols 1, 2       -> idle 1, 0, 0, 3 -> 1 + 0 + 0 + 3 = 4
    # mean over moves over the weight sum: (2 + 2.5 + 4) / (3 * 3) = 0.9444...
    (fleet, _drones), _ = _fly()
    assert fleet["weighted_idleness"][0] == pytest.approx(8.5 / 9)
    assert joint_weighted_idleness(PATHS, INTEREST, MASK)[0] == pytest.approx(8.5 / 9)
    # drone A alone leaves cols 2, 3 waiting: its own idleness is larger than the fleet's
    alone = path_metrics(PATHS[:, 0], INTEREST, MASK)["weighted_idleness"][0]
    assert alone > 8.5 / 9


def test_per_drone_path_figures_by_hand():
    # A: 0 1 0 1 - both later cells repeat the one two back: a loop of 3 moves, 2 reversals of 2.
    # B: 3 2 1 2 - one repeat: a loop of 2 moves, 1 reversal of 2.
    (fleet, drones), _ = _fly()
    assert drones["longest_loop"].tolist() == [[3.0, 2.0]]
    assert drones["reversal_share"].tolist() == [[1.0, 0.5]]
    assert drones["stuck_steps"].tolist() == [[3.0, 0.0]]  # stuck_min_moves=3: A's loop counts
    assert drones["drone_illegal_moves"].tolist() == [[0.0, 0.0]]
    assert fleet["longest_loop"][0] == 3.0 and fleet["stuck_steps"][0] == 3.0
    assert fleet["reversal_share"][0] == 0.75


def test_one_drone_weighted_idleness_is_the_single_definition():
    rng = np.random.default_rng(1)
    paths = np.stack([np.column_stack([np.zeros(31, int), rng.integers(0, 4, 31)]) for _ in range(5)])
    single = path_metrics(paths, INTEREST, MASK)["weighted_idleness"]
    assert np.array_equal(joint_weighted_idleness(paths[:, None], INTEREST, MASK), single)
    own = drone_path_metrics(paths[:, None], INTEREST, MASK)["own_weighted_idleness"][:, 0]
    assert np.array_equal(own, single)


def test_shared_cells_are_counted_per_drone():
    env = FleetEnv(ROW, n_drones=2, starts=[(0, 0), (0, 2)], max_steps=2)  # penalized
    env.reset(seed=0)
    env.step({"drone_0": E, "drone_1": W})  # both in col 1
    env.step({"drone_0": W, "drone_1": E})
    d = env.dynamics
    paths = np.array([[[[0, 0], [0, 1], [0, 0]], [[0, 2], [0, 1], [0, 2]]]])
    fleet, drones = fleet_metrics(d.visit_log(), paths, INTEREST, MASK, d.drone_illegal_moves, d.drone_shared_steps)
    assert drones["shared_steps"].tolist() == [[1.0, 1.0]] and fleet["shared_steps"][0] == 2.0


def test_revisit_shares_by_hand():
    # Last visit (move, drone) of each cell as the six moves are read (A before B in a step):
    # t=1: A -> col 1 (never visited: first), B -> col 2 (first)
    # t=2: A -> col 0 (A at 0: gap 2, self), B -> col 1 (A at 1: gap 1, other)
    # t=3: A -> col 1 (B at 2: gap 1, other), B -> col 2 (B at 1: gap 2, self)
    shares = revisit_shares(PATHS, window=20)
    assert shares["first_visit"][0] == pytest.approx(2 / 6)
    assert shares["self_revisit"][0] == pytest.approx(2 / 6)
    assert shares["other_revisit"][0] == pytest.approx(2 / 6)
    assert shares["late_revisit"][0] == 0.0
    assert shares["median_gap"][0] == 1.5  # gaps 2, 1, 1, 2
    # a window of one move: the two gap-2 self-revisits are late
    narrow = revisit_shares(PATHS, window=1)
    assert narrow["self_revisit"][0] == 0.0 and narrow["late_revisit"][0] == pytest.approx(2 / 6)
    assert narrow["other_revisit"][0] == pytest.approx(2 / 6)


def test_revisit_shares_of_a_fleet_that_never_returns():
    # two drones sweeping apart along a row of six cells: every move is a first visit
    paths = np.array([[[[0, 2], [0, 1], [0, 0]], [[0, 3], [0, 4], [0, 5]]]])
    shares = revisit_shares(paths)
    assert shares["first_visit"][0] == 1.0 and np.isnan(shares["median_gap"][0])
    for name in ("self_revisit", "other_revisit", "late_revisit"):
        assert shares[name][0] == 0.0


@pytest.mark.parametrize("bad, match", [(np.zeros((2, 3, 2)), "expected"), (PATHS[..., :1], "expected")])
def test_revisit_shares_rejects_a_path_of_another_shape(bad, match):
    with pytest.raises(ValueError, match=match):
        revisit_shares(bad)
