"""Maps whose flyable cells the 8-neighbour moves do not all join (maps.py, "Reachability").

The marsh: a main area with a lake hole and, across open water, an island. At 10 m cells the water
between them is three empty columns wide, so the island is cut off; at 40 m cells one cell spans
the water and the map is one area. Every figure below is counted by hand from the drawing.
"""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest

from etnapatrol import PatrolEnv
from etnapatrol.classical import BASELINES, make_baseline
from etnapatrol.cli import main
from etnapatrol.measures.evaluation import evaluate_policy
from etnapatrol.problem.gridmap import make_map
from etnapatrol.problem.maps import MapError, MapWarning, PatrolMap, flyable_components, load_map

RED = (0, 0, 255)
RED_HSV = ((0, 100, 100), (10, 255, 255))


def marsh_image(path):
    """120 x 120 px at 1 m/px: the main area is columns 0..63 with a lake at rows 50..69, columns
    20..39; the island is rows 40..79, columns 90..119."""
    img = np.full((120, 120, 3), 255, np.uint8)
    img[:, 0:64] = RED
    img[50:70, 20:40] = 255
    img[40:80, 90:120] = RED
    cv2.imwrite(str(path), img)
    return path


def make_marsh(tmp_path, cell_size_m=10, **kw):
    return make_map(marsh_image(tmp_path / "marsh.png"), tmp_path / f"marsh{cell_size_m}",
                    cell_size_m=cell_size_m, metres_per_pixel=1.0, hsv_ranges=RED_HSV, median_ksize=1,
                    preview=False, **kw)


# At 10 m: the main area is columns 0..5 (column 6 holds 4 red pixels of 10) less the lake's cells
# (rows 5..6, columns 2..3): 72 - 4 = 68 cells; the island is rows 4..7, columns 9..11: 12 cells.
MAIN_CELLS, ISLAND_CELLS = 68, 12


def island_mask():
    mask = np.zeros((12, 12), bool)
    mask[4:8, 9:12] = True
    return mask


def test_a_marsh_cut_in_two_warns_and_keeps_the_island_out_of_every_metric(tmp_path):
    with pytest.warns(MapWarning, match=r"2 areas .*sizes 68, 12.*12 cells outside the take-off cell's area \(68 cells\).*'largest' or 'error'"):
        m = make_marsh(tmp_path)
    assert m.area_sizes == (MAIN_CELLS, ISLAND_CELLS)
    assert (m.unreachable == island_mask()).all()
    assert (m.transit == island_mask()).all() and (m.interest[island_mask()] == 0).all()
    assert m.n_flyable == MAIN_CELLS + ISLAND_CELLS and int(m.metric_mask.sum()) == MAIN_CELLS
    assert not m.unreachable[m.takeoff]
    env = PatrolEnv(map=m, obs="position", max_steps=120)
    assert env.dynamics.n_metric == MAIN_CELLS              # kappa's denominator: the reachable area
    starts = np.unravel_index(env.dynamics.start_cells, m.shape)
    assert not island_mask()[starts].any()                  # no random start on the island


@pytest.mark.parametrize("name", list(BASELINES))
def test_no_baseline_makes_an_illegal_move_on_the_marsh(tmp_path, name):
    with pytest.warns(MapWarning):
        m = make_marsh(tmp_path)
    env = PatrolEnv(map=m, obs="position", max_steps=150)
    res = evaluate_policy(make_baseline(name), env, n_episodes=3, seed=0)
    assert (res.metrics["illegal_moves"] == 0).all()
    assert (res.visit_counts[:, island_mask()] == 0).all()
    if name in ("lawnmower", "tour"):   # 150 moves are enough to sweep the 68 reachable cells
        assert (res.metrics["coverage"] == 1.0).all()


def test_the_take_off_on_the_island_makes_the_island_the_patrolled_area(tmp_path):
    # The island's own area: the main area is then the unreachable part, and the sweeps stay legal.
    with pytest.warns(MapWarning, match="68 cells outside the take-off cell's area \\(12 cells\\)"):
        m = make_marsh(tmp_path, takeoff=(5, 10))
    assert int(m.metric_mask.sum()) == ISLAND_CELLS and m.metric_mask[island_mask()].all()
    env = PatrolEnv(map=m, obs="position", max_steps=60, start="takeoff")
    for name in ("lawnmower", "tour"):
        res = evaluate_policy(make_baseline(name), env, n_episodes=1, seed=0)
        assert res.metrics["illegal_moves"][0] == 0 and res.metrics["coverage"][0] == 1.0


def test_components_largest_drops_the_island_and_error_refuses_the_map(tmp_path):
    with pytest.warns(MapWarning, match="removed from the area"):
        m = make_marsh(tmp_path, components="largest")
    assert m.n_flyable == MAIN_CELLS and not m.grid[island_mask()].any() and not m.transit.any()
    with pytest.warns(MapWarning, match="components='largest'"):
        assert load_map(tmp_path / "marsh10").metadata["components"] == "largest"
    with pytest.raises(MapError, match="2 areas that 8-neighbour moves do not join .*sizes 68, 12.*--components"):
        make_map(marsh_image(tmp_path / "m.png"), tmp_path / "refused", cell_size_m=10, metres_per_pixel=1.0,
                 hsv_ranges=RED_HSV, median_ksize=1, preview=False, components="error")
    assert not (tmp_path / "refused").exists()          # checked before anything is written
    # grid.csv keeps the island; the folder's recorded choice is overridden by load_map(components=...)
    with pytest.raises(MapError, match="2 areas"):
        load_map(tmp_path / "marsh10", components="error")


def test_at_a_coarser_cell_the_water_is_bridged_and_the_map_is_one_area(tmp_path):
    # 40 m cells: column 0 and column 1 (24 red px of 40) are flyable on every row, and the
    # island's cell (1, 2) (30 px of 40 by 40 rows) touches (1, 1): one area of 7 cells.
    with warnings.catch_warnings():
        warnings.simplefilter("error", MapWarning)
        m = make_marsh(tmp_path, cell_size_m=40)
    assert m.grid.astype(int).tolist() == [[1, 1, 0], [1, 1, 1], [1, 1, 0]]
    assert m.area_sizes == (7,) and not m.unreachable.any()


def test_without_a_take_off_the_largest_area_is_the_main_one():
    grid = np.zeros((3, 6), int)
    grid[:, 3:] = 1          # 9 cells on the right
    grid[0:2, 0] = 1         # 2 cells on the left
    with pytest.warns(MapWarning, match=r"the 2 cells outside the largest area \(9 cells\)"):
        m = PatrolMap.from_arrays(grid)
    assert m.takeoff == (1, 4) and m.unreachable[:, 0].tolist() == [True, True, False]
    assert m.area_sizes == (9, 2)
    again = PatrolMap.from_arrays(m.grid, interest=m.interest, transit=m.transit, takeoff=m.takeoff)
    assert (again.transit == m.transit).all()   # idempotent: a rebuilt map (a run's JSON) is the same


def test_diagonal_neighbours_join_and_a_lone_cell_has_no_legal_move():
    labels, sizes = flyable_components(np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1]]))
    assert sizes.tolist() == [3] and labels.max() == 1      # a diagonal chain is one area
    labels, sizes = flyable_components(np.array([[1, 0, 1], [0, 0, 0], [1, 1, 0]]))
    assert sizes.tolist() == [1, 1, 2] and labels[2, 0] == labels[2, 1] == 3
    with pytest.raises(MapError, match=r"no legal move: the area of cell \(0, 0\) is that one cell"):
        PatrolMap.from_arrays([[1]])
    with pytest.raises(MapError, match="no legal move"):
        PatrolMap.from_arrays([[1, 0, 1]], takeoff=(0, 2))


def test_shipped_maps_are_one_area_each():
    for name, connectors in (("etna", "interest"), ("alps", "interest"), ("alps", "transit")):
        m = load_map(name, connectors=connectors)
        assert len(m.area_sizes) == 1 and not m.unreachable.any()


def test_gridmap_and_maps_show_report_the_areas_and_the_warning_is_one_line(tmp_path, capsys):
    image = marsh_image(tmp_path / "marsh.png")
    out = tmp_path / "marsh"
    args = ["gridmap", str(image), "-o", str(out), "--cell-size", "10", "--metres-per-pixel", "1",
            "--hsv-lower", "0,100,100", "--hsv-upper", "10,255,255", "--median", "1", "--no-preview"]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "2 areas under 8-neighbour moves, sizes 68, 12; 12 unreachable cells" in captured.out
    warning_lines = [ln for ln in captured.err.splitlines() if ln.strip()]
    assert len(warning_lines) == 1 and warning_lines[0].startswith("etnapatrol gridmap: warning: map 'marsh'")
    assert main(["maps", "show", str(out)]) == 0
    shown = capsys.readouterr().out
    assert "sizes 68, 12" in shown and shown.count("x") >= ISLAND_CELLS
    assert main(["maps", "show", str(out), "--components", "error"]) == 2
    assert "2 areas" in capsys.readouterr().err
    # train reads the map several times (its hash, its env): the warning is said once
    assert main(["train", "--map", str(out), "--obs", "position", "--budget", "smoke", "--episodes", "1",
                 "--max-steps", "5", "--out", str(tmp_path / "runs"), "--no-progress"]) == 0
    assert capsys.readouterr().err.count("warning: map 'marsh'") == 1
    # and so do evaluate and baselines, which open the run, its env and the map again
    for command in (["evaluate", "latest", "--dir", str(tmp_path / "runs"), "--episodes", "2"],
                    ["baselines", "--map", str(out), "--episodes", "2"]):
        assert main(command) == 0
        assert capsys.readouterr().err.count("warning: map 'marsh'") == 1, command


def test_gridmap_refuses_a_map_with_no_legal_move_in_one_line(tmp_path, capsys):
    img = np.full((30, 30, 3), 255, np.uint8)
    img[10:20, 10:20] = RED          # one cell of 10 m: the drone could never move
    cv2.imwrite(str(tmp_path / "dot.png"), img)
    code = main(["gridmap", str(tmp_path / "dot.png"), "-o", str(tmp_path / "dot"), "--cell-size", "10",
                 "--metres-per-pixel", "1", "--hsv-lower", "0,100,100", "--hsv-upper", "10,255,255",
                 "--median", "1", "--no-preview"])
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "no legal move" in lines[0] and "--cell-size" in lines[0]
    assert not (tmp_path / "dot").exists()
