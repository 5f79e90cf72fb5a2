"""One mission per drone (issue 20): a .plan (and WPL) per drone, one GeoJSON of every drone's
LineString, one PNG."""

import json

import numpy as np
import pytest

from etnapatrol.fleet.export import fleet_paths, write_fleet
from etnapatrol.problem.maps import MapError, load_map


def test_two_drone_plans_geojson_and_png(tmp_path):
    paths = fleet_paths("cyclic", "etna", 2, moves=60)
    takeoff = load_map("etna").takeoff
    assert paths[0].start == takeoff and max(abs(a - b) for a, b in zip(paths[1].start, takeoff)) == 1
    plans = write_fleet(paths, tmp_path / "etna-cyclic", "plan")
    assert [p.name for p in plans] == ["etna-cyclic-drone1.plan", "etna-cyclic-drone2.plan"]
    for plan, path in zip(plans, paths):
        data = json.loads(plan.read_text())
        items = data["mission"]["items"]
        waypoints = [i for i in items if i["command"] == 16]   # between the take-off and the return
        assert data["fileType"] == "Plan" and len(waypoints) == len(path.waypoints()[0])
        lon, lat = path.lonlat(path.cells[:1])[0]
        assert data["mission"]["plannedHomePosition"][:2] == pytest.approx([lat, lon])
    (geo,) = write_fleet(paths, tmp_path / "etna-cyclic.geojson", "geojson")
    features = json.loads(geo.read_text())["features"]
    assert [f["geometry"]["type"] for f in features] == ["LineString", "LineString"]
    assert [f["properties"]["drone"] for f in features] == [1, 2]
    assert len(features[0]["geometry"]["coordinates"]) == 61
    (png,) = write_fleet(paths, tmp_path / "etna-cyclic.png", "png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    wpl = write_fleet(paths, tmp_path / "m", "wpl")
    assert all(p.read_text().startswith("QGC WPL 110") for p in wpl)


def test_start_cells_and_bad_ones():
    paths = fleet_paths("partition", "alps", 2, moves=10, starts=[(3, 6), (7, 13)])
    assert [p.start for p in paths] == [(3, 6), (7, 13)]
    assert all(p.illegal_moves == 0 for p in paths)
    with pytest.raises(MapError, match="--start names 1 cell"):
        fleet_paths("cyclic", "etna", 2, moves=10, starts=[(5, 5)])
    with pytest.raises(ValueError, match="--moves 0"):
        fleet_paths("cyclic", "etna", 2, moves=0)
    with pytest.raises(ValueError, match="unknown export format 'kml'"):
        write_fleet(fleet_paths("cyclic", "etna", 1, moves=5), "x", "kml")


def test_each_drones_mission_ends_and_cruises_as_asked(tmp_path, capsys):
    from etnapatrol.cli import main

    assert main(["export", "--drones", "2", "--policy", "partition", "--map", "etna", "--moves", "40",
                 "--end", "land", "--speed", "9.5", "-o", str(tmp_path / "m.plan")]) == 0
    for k in (1, 2):
        data = json.loads((tmp_path / f"m-drone{k}.plan").read_text())
        items = data["mission"]["items"]
        assert items[0]["command"] == 22 and items[-1]["command"] == 21  # take-off ... land
        assert data["mission"]["cruiseSpeed"] == 9.5
    paths = fleet_paths("partition", "etna", 2, moves=40)
    (wpl, _) = write_fleet(paths, tmp_path / "w", "wpl", end="land")
    assert wpl.read_text().splitlines()[-1].split("\t")[3] == "21"
