"""Patrol export (etnapatrol.field.export, `etnapatrol export`): files read back with their own
formats' parsers (json for GeoJSON and .plan, pymavlink's loader for WPL) give the cell centres to
a metre, for a baseline and a trained run, on Etna and on a map made with `gridmap --anchor`."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
from pyproj import Geod

from etnapatrol.classical import make_baseline
from etnapatrol.cli import main
from etnapatrol.field.export import FORMATS, patrol_path, write_geojson, write_plan, write_png, write_wpl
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
    plan = json.loads(write_plan(tour_path, tmp_path / "p.plan", altitude_m=60, hold_s=2).read_text())
    assert (plan["fileType"], plan["version"], plan["groundStation"]) == ("Plan", 1, "QGroundControl")
    mission = plan["mission"]
    assert mission["version"] == 2 and len(mission["items"]) == 201     # a tour changes cell every move
    assert {(i["type"], i["command"], i["frame"], i["Altitude"]) for i in mission["items"]} == {
        ("SimpleItem", 16, 3, 60)}
    params = np.array([i["params"][4:7] for i in mission["items"]], dtype=float)
    assert (params[:, 2] == 60).all() and {i["params"][0] for i in mission["items"]} == {2}
    lon, lat = centres(etna, tour_path.cells)
    assert metres_between(params[:, 1], params[:, 0], lon, lat).max() < 1.0      # lat, lon in params 5, 6
    home_lat, home_lon, _alt = mission["plannedHomePosition"]
    (tlon,), (tlat,) = centres(etna, [etna.takeoff])
    assert metres_between(home_lon, home_lat, tlon, tlat) < 1.0
    assert [i["doJumpId"] for i in mission["items"]] == list(range(1, 202))


def test_wpl_round_trip_with_pymavlinks_loader(etna, tour_path, tmp_path):
    mavwp = pytest.importorskip("pymavlink.mavwp", reason="pymavlink (the test extra) reads WPL files")
    file = write_wpl(tour_path, tmp_path / "p.waypoints", altitude_m=45)
    assert file.read_text().splitlines()[0] == "QGC WPL 110"
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(file)) == 202                                # home + 201 waypoints
    home, items = loader.wp(0), [loader.wp(i) for i in range(1, 202)]
    (tlon,), (tlat,) = centres(etna, [etna.takeoff])
    assert home.current == 1 and metres_between(home.y, home.x, tlon, tlat) < 1.0
    assert {(w.command, w.frame, w.z) for w in items} == {(16, 3, 45.0)}
    lon, lat = centres(etna, tour_path.cells)
    got = np.array([(w.x, w.y) for w in items])                          # x latitude, y longitude
    assert metres_between(got[:, 1], got[:, 0], lon, lat).max() < 1.0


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
    plan = json.loads((tmp_path / "patrol.plan").read_text())
    items = plan["mission"]["items"]
    assert items and all(i["Altitude"] == 70 for i in items)
    lat, lon = np.array([i["params"][4] for i in items]), np.array([i["params"][5] for i in items])
    rows, cols = lonlat_to_cell(m, lon, lat)
    # every waypoint is a cell centre of the area, to a metre
    assert np.abs(rows - np.rint(rows)).max() * m.cell_size_m < 1.0
    assert np.abs(cols - np.rint(cols)).max() * m.cell_size_m < 1.0
    assert m.grid[np.rint(rows).astype(int), np.rint(cols).astype(int)].all()
    if where == "lake":   # the user's anchor: the first cell's centre is 50 m east and south of it
        (lon0,), (lat0,) = cell_centres_lonlat(m, [0], [0])
        assert metres_between(ANCHOR[1], ANCHOR[0], lon0, lat0) == pytest.approx(50 * 2 ** 0.5, abs=0.2)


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
