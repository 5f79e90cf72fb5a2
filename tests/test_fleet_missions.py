"""The committed two-drone Etna missions (issue 20, must show): results/fleet/ holds what
scripts/fleet_missions.py writes, one QGroundControl .plan a drone and one GeoJSON
FeatureCollection with one LineString a drone, flying the partition strategy's paths."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from etnapatrol.fleet.export import fleet_paths

ROOT = Path(__file__).resolve().parents[1]
SPEC = importlib.util.spec_from_file_location("fleet_missions", ROOT / "scripts" / "fleet_missions.py")
fleet_missions = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(fleet_missions)
STEM = ROOT / "results" / "fleet" / fleet_missions.stem("etna", "partition", 2)
NAV_WAYPOINT = 16


@pytest.fixture(scope="module")
def paths():
    return fleet_paths("partition", "etna", 2, moves=300)


def test_the_committed_plans_fly_the_strategy_paths(paths):
    for k, path in enumerate(paths):
        plan = json.loads(Path(f"{STEM}-drone{k + 1}.plan").read_text())
        assert (plan["fileType"], plan["groundStation"], plan["mission"]["version"]) == ("Plan", "QGroundControl", 2)
        waypoints = [item["params"][4:6] for item in plan["mission"]["items"] if item.get("command") == NAV_WAYPOINT]
        _steps, cells = path.waypoints()
        lon, lat = path.lonlat(cells).T
        np.testing.assert_allclose(waypoints, np.column_stack([lat, lon]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(plan["mission"]["plannedHomePosition"][:2], [lat[0], lon[0]], rtol=0, atol=1e-12)
    # the drones start from the take-off cell and its nearest cell, and split the area
    assert paths[0].start == tuple(paths[0].patrol_map.takeoff) and paths[1].start != paths[0].start
    assert {tuple(c) for c in paths[0].cells[60:].tolist()}.isdisjoint({tuple(c) for c in paths[1].cells[60:].tolist()})


def test_the_committed_geojson_has_one_line_a_drone(paths):
    data = json.loads(Path(f"{STEM}.geojson").read_text())
    assert data["type"] == "FeatureCollection" and len(data["features"]) == 2
    for k, (feature, path) in enumerate(zip(data["features"], paths)):
        assert feature["geometry"]["type"] == "LineString" and feature["properties"]["drone"] == k + 1
        np.testing.assert_allclose(feature["geometry"]["coordinates"], path.lonlat(), rtol=0, atol=1e-12)
    assert data["features"][0]["properties"]["colour"] != data["features"][1]["properties"]["colour"]
    assert Path(f"{STEM}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_script_writes_them_and_names_bad_input(tmp_path, capsys):
    assert fleet_missions.main(["--out", str(tmp_path), "--moves", "20", "--start", "14,7", "13,6"]) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["etna-partition-2drones-drone1.plan", "etna-partition-2drones-drone2.plan",
                     "etna-partition-2drones.geojson", "etna-partition-2drones.png"]
    capsys.readouterr()
    assert fleet_missions.main(["--out", str(tmp_path), "--start", "1,1"]) == 2
    err = capsys.readouterr().err
    assert "--start names 1 cell(s) for 2 drone(s)" in err and err.count("\n") == 1
