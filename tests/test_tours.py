"""OR-Tools' tours and balanced routes (etnapatrol.classical.tours), and the `tour` baseline that
flies the tour (issue 20: keep the shorter of OR-Tools' tour and the hand-written one)."""

import re
from pathlib import Path

import numpy as np
import pytest

from etnapatrol.classical.baselines import TourPolicy
from etnapatrol.classical.routing import routing
from etnapatrol.classical.tours import balanced_regions, closed_tour, tour_length, walk
from etnapatrol.problem.dynamics import neighbour_table
from etnapatrol.problem.env import PatrolEnv
from etnapatrol.problem.maps import PatrolMap

# A 4 x 6 block: a Hamiltonian cycle exists (24 moves through 24 cells), the shortest possible tour.
BLOCK = PatrolMap.from_arrays(np.ones((4, 6), dtype=bool), name="block", takeoff=(0, 0))
# Two 3 x 3 rooms joined by a one-cell corridor.
ROOMS = PatrolMap.from_arrays(np.array([[1, 1, 1, 0, 1, 1, 1]] * 3, dtype=bool) | np.array(
    [[0] * 7, [0, 0, 0, 1, 0, 0, 0], [0] * 7], dtype=bool), name="rooms", takeoff=(1, 0))
DOCS = Path(__file__).resolve().parents[1] / "docs" / "fleet.md"


def _distance(patrol_map):
    distance, first_move = routing(patrol_map.grid)
    cells = np.flatnonzero(patrol_map.grid.reshape(-1))
    return distance[np.ix_(cells, cells)], cells, first_move


def nearest_neighbour_two_opt(d: np.ndarray, rounds: int = 20) -> np.ndarray:
    """The hand-written tour the `tour` baseline flew before issue 20 (nearest neighbour from node
    0, then up to ``rounds`` passes of 2-opt), kept here as the alternative to compare with."""
    tour, unvisited = [0], set(range(1, len(d)))
    while unvisited:
        nxt = min(unvisited, key=lambda j: (d[tour[-1], j], j))
        tour.append(nxt)
        unvisited.remove(nxt)
    tour, n = np.array(tour), len(d)
    for _ in range(rounds):
        improved = False
        for i in range(1, n - 1):
            js = np.arange(i + 1, n)
            a, b, c, e = tour[i - 1], tour[i], tour[js], tour[(js + 1) % n]
            gain = d[a, b] + d[c, e] - d[a, c] - d[b, e]
            k = int(np.argmax(gain))
            if gain[k] > 1e-9:
                tour[i:js[k] + 1] = tour[i:js[k] + 1][::-1].copy()
                improved = True
        if not improved:
            break
    return tour


def _baseline_tour(name):
    """(metric-cell distances, the `tour` baseline's route as indices into them)."""
    env = PatrolEnv(name, start="takeoff")
    env.reset(seed=0)
    baseline = TourPolicy()
    baseline.reset(env)
    distance, _ = routing(env.patrol_map.grid)
    cells = np.flatnonzero(env.dynamics.metric_mask)
    return distance[np.ix_(cells, cells)], np.searchsorted(cells, baseline._route)


def test_closed_tour_is_optimal_on_a_block():
    d, cells, _ = _distance(BLOCK)
    tour = closed_tour(d)
    assert sorted(tour.tolist()) == list(range(24)) and tour[0] == 0
    assert tour_length(d, tour) == 24  # one move a cell: no tour is shorter


def test_walk_expands_a_tour_into_moves():
    d, cells, first_move = _distance(ROOMS)
    tour = closed_tour(d)
    cycle = walk(cells[tour], first_move, neighbour_table(ROOMS.grid))
    assert len(cycle) == tour_length(d, tour)
    # consecutive cells (and the last back to the first) are one legal move apart
    neighbours = neighbour_table(ROOMS.grid)
    for a, b in zip(cycle, np.roll(cycle, -1)):
        assert b in neighbours[a]
    assert set(cycle.tolist()) == set(cells.tolist())


def test_balanced_regions_split_every_cell_once_in_equal_shares():
    d, cells, _ = _distance(BLOCK)
    for n in (2, 3, 4):
        regions = balanced_regions(d, n)
        assert len(regions) == n
        assert sorted(np.concatenate(regions).tolist()) == list(range(24))
        assert {len(r) for r in regions} == {24 // n}


@pytest.mark.parametrize("name", ["etna", "alps"])
def test_the_tour_baseline_flies_the_ortools_tour_the_shorter_one(name):
    d, route = _baseline_tour(name)
    assert sorted(route.tolist()) == list(range(len(d)))
    kept, alternative = tour_length(d, route), tour_length(d, nearest_neighbour_two_opt(d))
    assert kept == tour_length(d, closed_tour(d))
    assert kept <= alternative
    assert kept >= len(d)  # a closed tour through n cells makes at least n moves


def test_ortools_tour_is_never_longer_than_nearest_neighbour_two_opt_on_small_areas():
    rng = np.random.default_rng(0)
    areas = [BLOCK.grid, ROOMS.grid]
    while len(areas) < 12:  # random blobs, kept when one 8-connected area
        grid = rng.random((7, 8)) < 0.7
        distance, _ = routing(grid)
        cells = np.flatnonzero(grid.reshape(-1))
        if cells.size > 3 and (distance[np.ix_(cells, cells)] >= 0).all():
            areas.append(grid)
    for grid in areas:
        distance, _ = routing(grid)
        cells = np.flatnonzero(grid.reshape(-1))
        d = distance[np.ix_(cells, cells)]
        assert tour_length(d, closed_tour(d)) <= tour_length(d, nearest_neighbour_two_opt(d))


def test_the_tour_lengths_in_the_docs_are_measured():
    table = DOCS.read_text().split("## OR-Tools tours and the `tour` baseline", 1)[1]
    for label, name in (("Etna", "etna"), ("Alps", "alps")):
        ortools, hand = map(int, re.search(rf"^\| {label} \| (\d+)[^|]*\| (\d+)", table, re.M).groups())
        d, route = _baseline_tour(name)
        assert (ortools, hand) == (tour_length(d, route), tour_length(d, nearest_neighbour_two_opt(d)))
