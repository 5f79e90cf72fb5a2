"""Tours and balanced routes over a map's cells with OR-Tools' routing solver (issue 20).

The single drone's ``tour`` baseline and the classical fleet strategies need two solved
problems, both on the shortest-path distances between cells (8-connected moves,
:func:`etnapatrol.classical.routing.routing`):

* :func:`closed_tour` - the shortest closed tour through a set of cells (a TSP: one vehicle,
  the first cell its depot);
* :func:`balanced_regions` - the cells split into N groups of (nearly) equal size, each an open
  route, of least total length: a VRP of N vehicles from a dummy depot at distance 0 from every
  cell, each vehicle carrying at most ceil(cells / N) cells (a capacity dimension). On these
  grids a route's length is about its cell count, so equal counts balance the routes; a global
  span cost on the lengths (OR-Tools' other balancing tool) balanced them alike on Etna, a little
  better on the Alps (two routes of 75 and 72 moves against 77 and 71), and made each solve 15
  to 60 times slower (10-22 s against 0.4-1 s). Every group holds at least floor(cells / N).

Both improve a first solution by ``GREEDY_DESCENT``, which stops at a local optimum: the result
is the same on every machine (a guided local search stops only at a time limit, so its result
would follow the machine's load). A tour keeps the shortest of three descents, from
``PATH_CHEAPEST_ARC``, ``PARALLEL_CHEAPEST_INSERTION`` and ``LOCAL_CHEAPEST_INSERTION`` (each
alone misses the optimum somewhere: the first finds 25 moves on a 4 x 6 block and 148 on the
Alps, the others 24 and 147); the regions start from ``PATH_CHEAPEST_ARC``. Measured: the Etna
tour is optimal (174 moves through 174 cells), the Alps tour 147 moves (a guided search given
60 s finds 147 too), against 179 and 150 for the nearest neighbour and 2-opt tour the ``tour``
baseline flew before (issue 20 kept the shorter; tests/test_tours.py compares them).
``time_limit_s`` is a guard that the committed maps never reach. Results are cached per input.

:func:`walk` expands a closed tour of waypoints into the cells a drone flies through, one a
move, along the shortest paths.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["closed_tour", "balanced_regions", "tour_length", "walk", "TIME_LIMIT_S"]

#: Seconds after which a search stops at its best solution so far (a guard: the greedy descent
#: ends at its local optimum within about a second on the committed maps).
TIME_LIMIT_S = 60


def tour_length(distance: np.ndarray, tour: np.ndarray) -> int:
    """Moves of the closed tour ``tour`` (cell indices) under ``distance`` (N, N)."""
    tour = np.asarray(tour, dtype=np.int64)
    return int(distance[tour, np.roll(tour, -1)].sum()) if len(tour) > 1 else 0


_TOUR_STARTS = ("PATH_CHEAPEST_ARC", "PARALLEL_CHEAPEST_INSERTION", "LOCAL_CHEAPEST_INSERTION")


def _solve(matrix: np.ndarray, n_vehicles: int, time_limit_s: float,
           first_solution: str = "PATH_CHEAPEST_ARC") -> list[list[int]]:
    """Routes (node lists, depot 0 left out) of ``n_vehicles`` from node 0 back to node 0, each
    through floor or ceil of (nodes - 1) / n_vehicles nodes."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    n = len(matrix)
    manager = pywrapcp.RoutingIndexManager(n, n_vehicles, 0)
    model = pywrapcp.RoutingModel(manager)
    moves = model.RegisterTransitMatrix(matrix.astype(np.int64).tolist())
    model.SetArcCostEvaluatorOfAllVehicles(moves)
    if n_vehicles > 1:
        count = model.RegisterUnaryTransitVector([0] + [1] * (n - 1))
        model.AddDimensionWithVehicleCapacity(count, 0, [-(-(n - 1) // n_vehicles)] * n_vehicles, True, "cells")
        cells = model.GetDimensionOrDie("cells")
        for v in range(n_vehicles):  # no short region: a soft bound (a hard one defeats the first solution)
            cells.SetCumulVarSoftLowerBound(model.End(v), (n - 1) // n_vehicles, 1000)
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = getattr(routing_enums_pb2.FirstSolutionStrategy, first_solution)
    params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GREEDY_DESCENT
    params.time_limit.FromMilliseconds(int(time_limit_s * 1000))
    solution = model.SolveWithParameters(params)
    if solution is None:
        raise RuntimeError("OR-Tools found no route (a distance matrix with unreachable cells?)")
    routes = []
    for v in range(n_vehicles):
        index, route = model.Start(v), []
        while not model.IsEnd(index):
            node = manager.IndexToNode(index)
            if node != 0:
                route.append(node)
            index = solution.Value(model.NextVar(index))
        routes.append(route)
    return routes


@lru_cache(maxsize=64)
def _closed_tour(distance_bytes: bytes, n: int, time_limit_s: float) -> tuple[int, ...]:
    distance = np.frombuffer(distance_bytes, dtype=np.int64).reshape(n, n)
    tours = [np.array([0, *_solve(distance, 1, time_limit_s, start)[0]]) for start in _TOUR_STARTS]
    return tuple(int(c) for c in min(tours, key=lambda tour: tour_length(distance, tour)))


def closed_tour(distance: np.ndarray, time_limit_s: float = TIME_LIMIT_S) -> np.ndarray:
    """The shortest closed tour OR-Tools finds through all N nodes of ``distance`` (N, N), as
    node indices starting at node 0. ``distance`` must be finite (one connected area)."""
    distance = np.ascontiguousarray(distance, dtype=np.int64)
    _check_connected(distance)
    if len(distance) <= 2:
        return np.arange(len(distance), dtype=np.int64)
    return np.array(_closed_tour(distance.tobytes(), len(distance), float(time_limit_s)), dtype=np.int64)


@lru_cache(maxsize=64)
def _balanced_regions(distance_bytes: bytes, n: int, n_regions: int,
                      time_limit_s: float) -> tuple[tuple[int, ...], ...]:
    distance = np.frombuffer(distance_bytes, dtype=np.int64).reshape(n, n)
    # node 0: a dummy depot at distance 0 from and to every cell, so each route is an open path
    matrix = np.zeros((n + 1, n + 1), dtype=np.int64)
    matrix[1:, 1:] = distance
    routes = _solve(matrix, n_regions, time_limit_s)
    return tuple(tuple(node - 1 for node in route) for route in routes)


def balanced_regions(distance: np.ndarray, n_regions: int, time_limit_s: float = TIME_LIMIT_S) -> list[np.ndarray]:
    """The N nodes of ``distance`` split into ``n_regions`` groups of floor or ceil of
    N / n_regions nodes each, open routes of least total length (each group in its route's order); every node
    in exactly one group."""
    distance = np.ascontiguousarray(distance, dtype=np.int64)
    _check_connected(distance)
    if n_regions < 1:
        raise ValueError(f"n_regions={n_regions}: split into at least one region")
    if n_regions == 1:
        return [np.arange(len(distance), dtype=np.int64)]
    if n_regions >= len(distance):
        return [np.array([i], dtype=np.int64) for i in range(len(distance))] + \
               [np.zeros(0, dtype=np.int64)] * (n_regions - len(distance))
    routes = _balanced_regions(distance.tobytes(), len(distance), int(n_regions), float(time_limit_s))
    return [np.array(r, dtype=np.int64) for r in routes]


def walk(tour_cells: np.ndarray, first_move: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """The cells (L,) a drone flies through going round the closed tour ``tour_cells`` (flat cell
    indices) along shortest paths, one cell a move: ``walk[i + 1]`` follows ``walk[i]``, and the
    last cell leads back to ``walk[0]``. L is the tour's length in moves."""
    tour_cells = np.asarray(tour_cells, dtype=np.int64)
    if len(tour_cells) == 1:
        return tour_cells.copy()
    cells = []
    for a, b in zip(tour_cells, np.roll(tour_cells, -1)):
        here = int(a)
        while here != b:
            cells.append(here)
            here = int(neighbours[here, first_move[here, b]])
    return np.array(cells, dtype=np.int64)


def _check_connected(distance: np.ndarray) -> None:
    if (distance < 0).any():
        raise ValueError("the cells are not all reachable from each other: route one connected area at a time")
