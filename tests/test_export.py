"""Patrol export (etnapatrol.field.export, `etnapatrol export`): files read back with their own
formats' parsers (json for GeoJSON, QGroundControl's rules for .plan (tests/qgc_plan.py),
pymavlink's loader for WPL) give the cell centres to a metre, for a baseline and a trained run,
on Etna and on a map made with `gridmap --anchor`; a .plan is a mission: take-off, waypoints,
return to launch or land, inside a geofence around the reachable cells."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
from matplotlib.path import Path as Polygon
from pyproj import Geod
from qgc_plan import PlanRejected, read_plan

from etnapatrol.classical import make_baseline
from etnapatrol.cli import main
from etnapatrol.field.export import (
    FORMATS, fence_polygon, patrol_path, write_geojson, write_plan, write_png, write_wpl,
)
from etnapatrol.problem.maps import (
    MapError, PatrolMap, cell_centres_lonlat, latlon_to_metres, load_map, lonlat_to_cell, map_frame,
)

torch.set_num_threads(1)
GEOD = Geod(ellps="WGS84")
ANCHOR = (46.52, 8.03)   # NW corner of the user's map (Swiss Alps), latitude, longitude


def metres_between(lon_a, lat_a, lon_b, lat_b) -> np.ndarray:
    """Geodesic distances (WGS 84) between points a and b, broadcast."""
    lon_a, lat_a, lon_b, lat_b = np.broadcast_arrays(*(np.asarray(v, np.float64) for v in (lon_a, lat_a, lon_b, lat_b)))
    return np.asarray(GEOD.inv(lon_a, lat_a, lon_b, lat_b)[2])


def centres(m, cells):
    cells = np.asarray(cells)
    return cell_centres_lonlat(m, cells[:, 0], cells[:, 1])


@pytest.fixture(scope="module")
def etna():
    return load_map("etna")


@pytest.fixture(scope="module")
def tour_path(etna):
    return patrol_path(make_baseline("tour"), etna, moves=200)


# ---- the projection -------------------------------------------------------------------------


def test_cells_are_laid_north_up_on_a_plane_at_the_anchor(etna):
    # the NW corner of cell (0, 0) is the anchor (a cell centre is at whole row/col numbers)
    row, col = lonlat_to_cell(etna, 14.955, 37.78)
    assert row == pytest.approx(-0.5, abs=1e-9) and col == pytest.approx(-0.5, abs=1e-9)
    lon, lat = centres(etna, [(0, 0), (0, 14), (15, 0)])
    # ground metres: 14 cells east and 15 cells south are 7,000 m and 7,500 m on the ellipsoid
    assert metres_between(lon[0], lat[0], lon[1:], lat[1:]) == pytest.approx([7000, 7500], rel=1e-4)
    assert lon[2] == pytest.approx(lon[0], abs=1e-5) and lat[1] == pytest.approx(lat[0], abs=1e-4)  # north-up
    # and the gridmap pipeline's local equirectangular plane (maps.latlon_to_metres, which placed
    # the craters in their cells) agrees to within 10 m over the whole map (7.5 m at the far
    # corner: that plane's own error, its cos(lat) fixed at the anchor)
    for r, c in [(6, 6), (15, 14), (0, 14)]:
        (plon,), (plat,) = centres(etna, [(r, c)])
        east, south = latlon_to_metres(37.78, 14.955, plat, plon)
        assert np.hypot(east - (c + 0.5) * 500, south - (r + 0.5) * 500) < 10


def test_a_utm_frame_uses_the_anchors_zone():
    m = PatrolMap.from_arrays(np.ones((3, 4)), cell_size_m=1000,
                              metadata={"anchor": {"lat": 46.84, "lon": 9.77, "frame": "utm"}})
    transformer, crs, east0, north0 = map_frame(m)
    assert crs.to_epsg() == 32632                        # 9.77 E: UTM zone 32 north
    (lon,), (lat,) = centres(m, [(0, 0)])
    east, north = transformer.transform(lon, lat, direction="INVERSE")
    assert (east - east0, north0 - north) == pytest.approx((500, 500), abs=1e-6)
    with pytest.raises(MapError, match="frame 'lambert' is unknown"):
        map_frame(PatrolMap.from_arrays(np.ones((2, 2)), metadata={"anchor": {"lat": 1, "lon": 1, "frame": "lambert"}}))


def test_a_map_without_an_anchor_names_the_gridmap_option():
    m = PatrolMap.from_arrays(np.ones((2, 3)))
    with pytest.raises(MapError, match="no geographic anchor.*gridmap ... --anchor LAT,LON"):
        patrol_path(make_baseline("tour"), m, moves=5).lonlat()


# ---- the path ----------------------------------------------------------------------------------


def test_the_path_starts_where_asked_and_moves_one_cell_at_a_time(etna, tour_path):
    assert tour_path.start == etna.takeoff and tour_path.moves == 200 and tour_path.illegal_moves == 0
    steps = np.abs(np.diff(tour_path.cells, axis=0))
    assert steps.max() == 1 and (steps.sum(axis=1) > 0).all()    # a tour never stays in place
    assert etna.grid[tuple(tour_path.cells.T)].all()
    mower = patrol_path(make_baseline("lawnmower"), etna, moves=30, start=(5, 5))
    assert mower.start == (5, 5) and mower.illegal_moves == 0
    a, b, c = (patrol_path(make_baseline("random"), etna, moves=30, seed=s).cells for s in (1, 1, 2))
    assert (a == b).all() and not (a == c).all()    # the seed decides a random walk
    with pytest.raises(MapError, match=r"start cell \(0, 0\) is not a flyable cell"):
        patrol_path(make_baseline("tour"), etna, moves=5, start=(0, 0))


# ---- the files, read back ---------------------------------------------------------------------


def test_geojson_round_trip(etna, tour_path, tmp_path):
    data = json.loads(write_geojson(tour_path, tmp_path / "p.geojson").read_text())
    line, *points = data["features"]
    assert data["type"] == "FeatureCollection" and line["geometry"]["type"] == "LineString"
    coords = np.array(line["geometry"]["coordinates"])
    assert coords.shape == (201, 2)
    assert (np.abs(coords[:, 0] - 15.0) < 0.1).all() and (np.abs(coords[:, 1] - 37.75) < 0.1).all()  # [lon, lat]
    lon, lat = centres(etna, tour_path.cells)
    assert metres_between(coords[:, 0], coords[:, 1], lon, lat).max() < 1.0
    assert [p["properties"]["step"] for p in points] == list(range(201))
    for p in points[::17]:
        r, c = p["properties"]["row"], p["properties"]["col"]
        assert (r, c) == tuple(tour_path.cells[p["properties"]["step"]])
        assert p["properties"]["interest"] == etna.interest[r, c]
        (plon,), (plat,) = centres(etna, [(r, c)])
        assert metres_between(*p["geometry"]["coordinates"], plon, plat) < 1.0


def test_plan_round_trip(etna, tour_path, tmp_path):
    plan = read_plan(write_plan(tour_path, tmp_path / "p.plan", altitude_m=60, hold_s=2, speed_m_s=12))
    takeoff, *waypoints, rtl = plan["items"]
    assert len(waypoints) == 201                                        # a tour changes cell every move
    assert [i["doJumpId"] for i in plan["items"]] == list(range(1, 204))
    assert all(i["autoContinue"] for i in plan["items"]) and plan["cruise_speed"] == 12
    home_lat, home_lon, home_alt = plan["home"]
    (tlon,), (tlat,) = centres(etna, [etna.takeoff])
    assert metres_between(home_lon, home_lat, tlon, tlat) < 1.0 and home_alt == 0
    # take-off (MAV_CMD_NAV_TAKEOFF) over home, up to the altitude above home (frame 3)
    assert (takeoff["command"], takeoff["frame"], takeoff["params"][6]) == (22, 3, 60)
    assert metres_between(takeoff["params"][5], takeoff["params"][4], home_lon, home_lat) < 1.0
    # waypoints (MAV_CMD_NAV_WAYPOINT): lat, lon in params 5, 6; hold in param 1
    assert {(i["command"], i["frame"], i["params"][6], i["params"][0]) for i in waypoints} == {(16, 3, 60, 2)}
    params = np.array([i["params"][4:6] for i in waypoints])
    lon, lat = centres(etna, tour_path.cells)
    assert metres_between(params[:, 1], params[:, 0], lon, lat).max() < 1.0
    # return to launch (MAV_CMD_NAV_RETURN_TO_LAUNCH) takes no position (frame 2, MAV_FRAME_MISSION)
    assert (rtl["command"], rtl["frame"]) == (20, 2)


def test_a_plan_can_end_in_a_landing_where_the_patrol_ends(etna, tour_path, tmp_path):
    plan = read_plan(write_plan(tour_path, tmp_path / "p.plan", end="land"))
    land = plan["items"][-1]
    (elon,), (elat,) = centres(etna, tour_path.cells[-1:])
    assert (land["command"], land["frame"], land["params"][6]) == (21, 3, 0)   # MAV_CMD_NAV_LAND
    assert metres_between(land["params"][5], land["params"][4], elon, elat) < 1.0
    with pytest.raises(ValueError, match="--end 'hover': choose rtl or land"):
        write_plan(tour_path, tmp_path / "q.plan", end="hover")


@pytest.mark.parametrize("name", ["etna", "alps"])
def test_the_geofence_holds_every_reachable_cell_and_no_more_than_their_hull(name, tmp_path):
    m = load_map(name)
    path = patrol_path(make_baseline("tour"), m, moves=20)
    plan = read_plan(write_plan(path, tmp_path / "p.plan"))
    (fence,) = plan["polygons"]
    assert fence["inclusion"] is True and plan["circles"] == [] and plan["rally_points"] == []
    lat, lon = np.array(fence["polygon"]).T
    # each vertex is a corner of a cell (half-way between cell centres), to a metre
    rows, cols = lonlat_to_cell(m, lon, lat)
    assert np.abs(rows - np.rint(rows - 0.5) - 0.5).max() * m.cell_size_m < 1.0
    assert np.abs(cols - np.rint(cols - 0.5) - 0.5).max() * m.cell_size_m < 1.0
    # every reachable cell centre lies inside the fence; on the map's grid, the fence is convex
    # and encloses nothing beyond the hull of those cells' corners
    polygon = Polygon(np.column_stack([cols, rows]))
    reachable = np.argwhere(m.grid & ~m.unreachable)
    assert polygon.contains_points(reachable[:, ::-1]).all()
    corners = np.concatenate([reachable + [dr, dc] for dr in (-0.5, 0.5) for dc in (-0.5, 0.5)])
    assert rows.min() == pytest.approx(corners[:, 0].min(), abs=1e-3)
    assert rows.max() == pytest.approx(corners[:, 0].max(), abs=1e-3)
    assert cols.min() == pytest.approx(corners[:, 1].min(), abs=1e-3)
    assert cols.max() == pytest.approx(corners[:, 1].max(), abs=1e-3)
    edges = np.diff(np.column_stack([cols, rows])[np.r_[0:len(cols), 0, 1]], axis=0)
    turns = edges[:-1, 0] * edges[1:, 1] - edges[:-1, 1] * edges[1:, 0]   # z of each corner's cross product
    assert (turns > 0).all() or (turns < 0).all()
    assert len(fence_polygon(m)) == len(lat)


def test_qgc_rules_refuse_what_qgroundcontrol_refuses(tour_path, tmp_path):
    """The reader is no rubber stamp: each rule, broken once, is refused."""
    good = json.loads(write_plan(tour_path, tmp_path / "p.plan").read_text())
    breaks = {
        "fileType": lambda p: p.update(fileType="Mission"),
        "mission version": lambda p: p["mission"].update(version=1),
        "item type": lambda p: p["mission"]["items"][0].update(type="ComplexItem"),
        "six params": lambda p: p["mission"]["items"][1]["params"].pop(),
        "autoContinue": lambda p: p["mission"]["items"][1].pop("autoContinue"),
        "fence version": lambda p: p["geoFence"].update(version=3),
        "polygon version": lambda p: p["geoFence"]["polygons"][0].update(version=2),
        "inclusion": lambda p: p["geoFence"]["polygons"][0].pop("inclusion"),
        "two vertices": lambda p: p["geoFence"]["polygons"][0].update(polygon=[[37.7, 15.0], [37.8, 15.0]]),
        "rally version": lambda p: p["rallyPoints"].update(version=1),
        "home": lambda p: p["mission"].update(plannedHomePosition=[95.0, 15.0, 0]),
    }
    for change in breaks.values():
        plan = json.loads(json.dumps(good))
        change(plan)
        (tmp_path / "bad.plan").write_text(json.dumps(plan))
        with pytest.raises(PlanRejected):
            read_plan(tmp_path / "bad.plan")
    read_plan(tmp_path / "p.plan")   # and the file as written passes


def test_wpl_round_trip_with_pymavlinks_loader(etna, tour_path, tmp_path):
    mavwp = pytest.importorskip("pymavlink.mavwp", reason="pymavlink (the test extra) reads WPL files")
    file = write_wpl(tour_path, tmp_path / "p.waypoints", altitude_m=45, end="land")
    assert file.read_text().splitlines()[0] == "QGC WPL 110"
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(file)) == 204                          # home, take-off, 201 waypoints, land
    home, takeoff, *items, land = [loader.wp(i) for i in range(204)]
    (tlon,), (tlat,) = centres(etna, [etna.takeoff])
    assert home.current == 1 and metres_between(home.y, home.x, tlon, tlat) < 1.0
    assert (takeoff.command, takeoff.frame, takeoff.z) == (22, 3, 45.0)
    assert metres_between(takeoff.y, takeoff.x, tlon, tlat) < 1.0
    assert {(w.command, w.frame, w.z) for w in items} == {(16, 3, 45.0)}
    lon, lat = centres(etna, tour_path.cells)
    got = np.array([(w.x, w.y) for w in items])                          # x latitude, y longitude
    assert metres_between(got[:, 1], got[:, 0], lon, lat).max() < 1.0
    (elon,), (elat,) = centres(etna, tour_path.cells[-1:])
    assert (land.command, land.z) == (21, 0) and metres_between(land.y, land.x, elon, elat) < 1.0
    # the default end: return to launch, the same items as the .plan's
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(write_wpl(tour_path, tmp_path / "r.waypoints"))) == 204
    plan = read_plan(write_plan(tour_path, tmp_path / "r.plan"))
    assert [(loader.wp(i).command, loader.wp(i).frame) for i in range(1, 204)] == [
        (i["command"], i["frame"]) for i in plan["items"]]


def test_png_is_written(tour_path, tmp_path):
    file = write_png(tour_path, tmp_path / "p.png")
    image = cv2.imread(str(file))
    assert image is not None and image.shape[0] > 200 and image.shape[1] > 200


# ---- the command -------------------------------------------------------------------------------


def alpine_lake(path):
    """A 60 x 80 px area at 10 m/px with a notch: 6 x 8 cells of 100 m."""
    img = np.full((60, 80, 3), 255, np.uint8)
    img[:, :] = (0, 0, 255)
    img[0:30, 60:80] = 255
    cv2.imwrite(str(path), img)
    return path


@pytest.fixture(scope="module")
def user_map(tmp_path_factory):
    folder = tmp_path_factory.mktemp("user") / "lake"
    image = alpine_lake(folder.parent / "lake.png")
    assert main(["gridmap", str(image), "-o", str(folder), "--cell-size", "100", "--metres-per-pixel", "10",
                 "--hsv-lower", "0,100,100", "--hsv-upper", "10,255,255", "--median", "1",
                 "--anchor", f"{ANCHOR[0]},{ANCHOR[1]}", "--no-preview"]) == 0
    return folder


@pytest.fixture(scope="module")
def trained_runs(tmp_path_factory, user_map):
    """Tiny trained runs (position obs, 3 episodes x 15 moves) on Etna and on the user's map."""
    out = tmp_path_factory.mktemp("runs")
    tiny = ["--obs", "position", "--budget", "smoke", "--episodes", "3", "--max-steps", "15",
            "--set", "batch_size=8", "--set", "network_size=0.1", "--no-progress", "--out", str(out)]
    runs = {}
    for name, map_arg in (("etna", "etna"), ("lake", str(user_map))):
        before = set(out.iterdir())
        assert main(["train", "--map", map_arg, *tiny]) == 0
        (runs[name],) = set(out.iterdir()) - before
    return runs


@pytest.mark.parametrize("where", ["etna", "lake"])
@pytest.mark.parametrize("who", ["run", "tour"])
def test_export_command_writes_all_four_formats(capsys, tmp_path, user_map, trained_runs, where, who):
    source = [str(trained_runs[where])] if who == "run" else ["--policy", "tour", "--map",
                                                              "etna" if where == "etna" else str(user_map)]
    m = load_map("etna" if where == "etna" else user_map)
    for fmt, (_writer, suffix) in FORMATS.items():
        out = tmp_path / f"patrol{suffix}"
        assert main(["export", *source, "--moves", "25", "--altitude", "70", "-o", str(out)]) == 0
        assert out.stat().st_size > 0 and f"({fmt})" in capsys.readouterr().out
    plan = read_plan(tmp_path / "patrol.plan")
    items = [i for i in plan["items"] if i["command"] == 16]
    assert [i["command"] for i in plan["items"]] == [22, *[16] * len(items), 20] and plan["polygons"]
    assert items and all(i["params"][6] == 70 for i in items)
    lat, lon = np.array([i["params"][4] for i in items]), np.array([i["params"][5] for i in items])
    rows, cols = lonlat_to_cell(m, lon, lat)
    # every waypoint is a cell centre of the area, to a metre
    assert np.abs(rows - np.rint(rows)).max() * m.cell_size_m < 1.0
    assert np.abs(cols - np.rint(cols)).max() * m.cell_size_m < 1.0
    assert m.grid[np.rint(rows).astype(int), np.rint(cols).astype(int)].all()
    if where == "lake":   # the user's anchor: the first cell's centre is 50 m east and south of it
        (lon0,), (lat0,) = cell_centres_lonlat(m, [0], [0])
        assert metres_between(ANCHOR[1], ANCHOR[0], lon0, lat0) == pytest.approx(50 * 2 ** 0.5, abs=0.2)


def test_export_flies_a_run_with_lookahead(capsys, tmp_path, trained_runs):
    out = tmp_path / "look.geojson"
    assert main(["export", str(trained_runs["etna"]), "--lookahead", "2", "--moves", "10", "-o", str(out)]) == 0
    assert "weights, lookahead 2) on etna, 10 moves" in capsys.readouterr().out
    assert main(["export", "--policy", "tour", "--lookahead", "2", "-o", str(tmp_path / "x.plan")]) == 2
    assert "--lookahead searches a trained single-drone agent's Q-values" in capsys.readouterr().err


def test_export_flies_a_learned_planner_from_its_search_file(capsys, tmp_path):
    from etnapatrol.classical.scored import Coefficients
    from etnapatrol.runs.policy_search import SearchResult

    search = SearchResult(coefficients=Coefficients(distance=1.3, near=0.5), maps=["etna", "alps"], seed=0,
                          training_wi=1.0, hand_training_wi=2.0, n_starts=1, generations=1, evaluations=1,
                          seconds=0.1).save(tmp_path / "pooled.json")
    out = tmp_path / "learned.plan"
    assert main(["export", "--policy", "planner-learned", "--weights", str(search), "--map", "alps",
                 "--moves", "40", "-o", str(out)]) == 0
    assert "planner-learned on alps, 40 moves" in capsys.readouterr().out
    assert len(read_plan(out)["items"]) > 2  # take-off, waypoints, return to launch
    (tmp_path / "bad.json").write_text("[1, 2]")
    for argv, message in [([], "give its file with --weights"),
                          (["--weights", str(tmp_path / "none.json")], "no such scored-planner file"),
                          (["--weights", str(tmp_path / "bad.json")], "not a scored-planner file")]:
        assert main(["export", "--policy", "planner-learned", *argv, "-o", str(tmp_path / "x.plan")]) == 2
        lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(lines) == 1 and message in lines[0], lines
    assert main(["export", "--policy", "tour", "--weights", str(search), "-o", str(tmp_path / "x.plan")]) == 2
    assert "use it with one of them" in capsys.readouterr().err


def test_export_flies_the_rollout_over_learned_planners(capsys, tmp_path):
    """--policy rollout-learned: the rollout over the searches' planners and the hand one, the goal
    table's learned row, flown move for move as MultiBaseRollout flies it; its bad input in one line."""
    import numpy as np

    from etnapatrol.classical.rollout import MultiBaseRollout, RolloutPlanner
    from etnapatrol.classical.scored import Coefficients, ScoredRollout
    from etnapatrol.field.export import patrol_path
    from etnapatrol.runs.policy_search import SearchResult

    coefficients = [Coefficients(distance=1.3, near=0.5), Coefficients(arrive=0.8, left=-0.7)]
    files = [SearchResult(coefficients=c, maps=["etna"], seed=k, training_wi=1.0, hand_training_wi=2.0,
                          n_starts=1, generations=1, evaluations=1, seconds=0.1).save(tmp_path / f"etna_seed{k}.json")
             for k, c in enumerate(coefficients)]
    out = tmp_path / "ensemble.geojson"
    assert main(["export", "--policy", "rollout-learned", "--weights", *map(str, files), "--map", "etna",
                 "--moves", "30", "-o", str(out)]) == 0
    assert "rollout-learned (2 searches, horizon 100) on etna, 30 moves" in capsys.readouterr().out
    flown = json.loads(out.read_text())
    same = patrol_path(MultiBaseRollout([ScoredRollout(c) for c in coefficients] + [RolloutPlanner()]),
                       "etna", moves=30)
    points = [f["properties"] for f in flown["features"] if f["geometry"]["type"] == "Point"]
    steps, cells = same.waypoints()  # cells: (row, col) a waypoint
    assert [(p["step"], p["row"], p["col"]) for p in points] == [
        (int(t), int(r), int(c)) for t, (r, c) in zip(steps, cells)]
    assert len({tuple(c) for c in cells.tolist()}) > 10  # a patrol, not a drone parked on its start
    for argv, message in [([], "give their files with --weights"),
                          (["--weights", str(files[0]), str(tmp_path / "none.json")], "no such scored-planner file")]:
        assert main(["export", "--policy", "rollout-learned", *argv, "-o", str(tmp_path / "x.plan")]) == 2
        lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(lines) == 1 and message in lines[0], lines
    assert main(["export", "--policy", "planner-learned", "--weights", *map(str, files),
                 "-o", str(tmp_path / "x.plan")]) == 2
    assert "--weights names 2 files" in capsys.readouterr().err
    assert main(["export", "--policy", "tour", "--horizon", "300", "-o", str(tmp_path / "x.plan")]) == 2
    assert "--horizon is the rollout's" in capsys.readouterr().err
    far = tmp_path / "far.geojson"
    assert main(["export", "--policy", "rollout-learned", "--weights", *map(str, files), "--horizon", "300",
                 "--moves", "30", "-o", str(far)]) == 0
    assert "rollout-learned (2 searches, horizon 300) on etna" in capsys.readouterr().out


def test_export_errors_are_one_line(capsys, tmp_path, trained_runs):
    cases = [
        (["--policy", "tour", "-o", str(tmp_path / "x.kml")], "add --format"),
        (["--policy", "nope", "-o", str(tmp_path / "x.plan")], "unknown baseline 'nope'"),
        (["-o", str(tmp_path / "x.plan")], "give a trained RUN or --policy NAME"),
        (["--policy", "tour", "--start", "0,0", "-o", str(tmp_path / "x.plan")], "not a flyable cell"),
        (["--policy", "tour", "-o", str(tmp_path)], "is a folder"),
        (["nosuchrun", "--dir", str(tmp_path), "-o", str(tmp_path / "x.plan")], "--policy NAME"),
    ]
    for argv, message in cases:
        assert main(["export", *argv]) == 2
        lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("etnapatrol export: error:") and message in lines[0]
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "grid.csv").write_text("1,1\n1,1\n")
    (bare / "metadata.json").write_text('{"cell_size_m": 100}')
    assert main(["export", "--policy", "tour", "--map", str(bare), "-o", str(tmp_path / "x.plan")]) == 2
    assert "--anchor LAT,LON" in capsys.readouterr().err
    assert not (tmp_path / "x.plan").exists()


def test_a_run_cannot_be_exported_on_a_map_its_network_cannot_read(capsys, tmp_path):
    # an rgb state is the map's own shape: Etna's 16 x 15 network cannot read the Alps' 15 x 16
    out = tmp_path / "runs"
    assert main(["train", "--map", "etna", "--obs", "rgb", "--budget", "smoke", "--episodes", "1",
                 "--max-steps", "5", "--set", "network_size=0.1", "--no-progress", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["export", "latest", "--dir", str(out), "--map", "alps", "-o", str(tmp_path / "x.plan")]) == 2
    line = capsys.readouterr().err.strip()
    assert "observations of shape (3, 16, 15)" in line and "(3, 15, 16)" in line and "leave out --map" in line
