"""PatrolMap, map folders and load_map (SPEC §1): hand-made arrays and folders, and every bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from etnapatrol.problem.maps import MapError, PatrolMap, default_takeoff, list_maps, load_map, maps_dir

PLUS = np.array([[0, 1, 0],
                 [1, 1, 1],
                 [0, 1, 0]])


def write_folder(folder: Path, grid: str | None = "1,1\n1,0\n", interest: str | None = None,
                 metadata: dict | str | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    if grid is not None:
        (folder / "grid.csv").write_text(grid)
    if interest is not None:
        (folder / "interest.csv").write_text(interest)
    if metadata is None:
        metadata = {"cell_size_m": 250}
    (folder / "metadata.json").write_text(metadata if isinstance(metadata, str) else json.dumps(metadata))
    return folder


# ---- from_arrays ---------------------------------------------------------------------------


def test_from_arrays_defaults_homogeneous_interest_and_centroid_takeoff():
    m = PatrolMap.from_arrays(PLUS)
    assert m.shape == (3, 3) and m.n_flyable == 5 and m.name == "custom" and m.cell_size_m == 500
    assert m.grid.dtype == bool and m.interest.dtype == np.float64 and m.transit.dtype == bool
    assert m.interest.tolist() == (PLUS * 255.0).tolist()
    assert m.takeoff == (1, 1)
    assert not m.transit.any() and m.folder is None


def test_default_takeoff_is_the_flyable_cell_nearest_the_centroid():
    # An L: cells (0,0), (1,0), (2,0), (2,1), (2,2); centroid (1.4, 0.6): nearest is (1, 0) at 0.72
    # ((2, 1) is at 0.72 too: ties go to the smaller row).
    grid = np.array([[1, 0, 0], [1, 0, 0], [1, 1, 1]])
    assert default_takeoff(grid) == (1, 0)
    # a ring: the centroid (1, 1) is not flyable; the four side cells tie, the first is (0, 1)
    ring = np.ones((3, 3), int)
    ring[1, 1] = 0
    assert default_takeoff(ring) == (0, 1)


def test_arrays_are_read_only_and_relevance_is_a_fresh_copy():
    m = PatrolMap.from_arrays(PLUS, interest=PLUS * 100)
    with pytest.raises(ValueError):
        m.grid[0, 0] = True
    with pytest.raises(ValueError):
        m.interest[1, 1] = 0
    r = m.relevance("interest")
    r[1, 1] = 0
    assert m.interest[1, 1] == 100
    assert m.relevance("homogeneous").tolist() == (PLUS * 255.0).tolist()
    with pytest.raises(MapError, match="unknown relevance 'uniform'; use 'interest' or 'homogeneous'"):
        m.relevance("uniform")


def test_transit_cells_have_zero_interest_and_leave_the_metric_mask():
    transit = np.zeros((3, 3), bool)
    transit[0, 1] = True
    m = PatrolMap.from_arrays(PLUS, interest=PLUS * 100, transit=transit)
    assert m.interest[0, 1] == 0 and m.transit[0, 1]
    assert m.n_flyable == 5 and m.metric_mask.sum() == 4
    homogeneous = m.relevance("homogeneous")
    assert homogeneous[0, 1] == 0 and homogeneous[1, 1] == 255


@pytest.mark.parametrize("kwargs, message", [
    (dict(grid=np.zeros((2, 2))), "has no flyable cell"),
    (dict(grid=np.array([[0, 2]])), "must hold 0 \\(outside\\) and 1 \\(flyable\\) only"),
    (dict(grid=np.array([1, 1])), "non-empty 2-D array"),
    (dict(grid=PLUS, interest=PLUS * 300), "interest 300 at line 1, column 2 .*outside 0..255"),
    (dict(grid=PLUS, interest=PLUS * -1), "interest -1 .* outside 0..255"),
    (dict(grid=PLUS, interest=np.full((3, 3), 10)), "interest 10 at line 1, column 1 .* outside the area"),
    (dict(grid=PLUS, interest=np.full((3, 3), np.nan)), "must be finite"),
    (dict(grid=PLUS, interest=np.ones((2, 2))), "interest has shape \\(2, 2\\), the grid \\(3, 3\\)"),
    (dict(grid=PLUS, takeoff=(0, 0)), "take-off cell \\(0, 0\\) is not on the area .* nearest flyable cell is \\(0, 1\\)"),
    (dict(grid=PLUS, takeoff=(3, 0)), "take-off cell \\(3, 0\\) is off the grid of 3 rows x 3 columns"),
    (dict(grid=PLUS, takeoff=(0.5, 1)), "must be two integers"),
    (dict(grid=PLUS, cell_size_m=-5), "cell_size_m must be a positive number"),
    (dict(grid=PLUS, transit=np.ones((3, 3))), "transit cell \\(0, 0\\) is not flyable"),
])
def test_from_arrays_rejects_bad_input(kwargs, message):
    with pytest.raises(MapError, match=message):
        PatrolMap.from_arrays(**kwargs)


# ---- folders -------------------------------------------------------------------------------


def test_save_and_read_back_a_folder(tmp_path):
    transit = np.zeros((3, 3), bool)
    transit[1, 0] = True
    m = PatrolMap.from_arrays(PLUS, interest=PLUS * 64, name="plus", takeoff=(2, 1), cell_size_m=250,
                              transit=transit, metadata={"provenance": "hand-made"})
    folder = m.save(tmp_path / "plus")
    assert (folder / "grid.csv").read_text() == "0,1,0\n1,1,1\n0,1,0\n"
    assert (folder / "interest.csv").read_text() == "0,64,0\n0,64,64\n0,64,0\n"
    back = load_map(folder)
    assert back.name == "plus" and back.cell_size_m == 250 and back.takeoff == (2, 1)
    assert back.metadata["provenance"] == "hand-made" and back.folder == folder
    assert back.connector_cells == [(1, 0)]
    assert not back.transit.any()          # default: connectors keep their (here zero) interest
    assert load_map(folder, connectors="transit").transit.tolist() == transit.tolist()


def test_folder_without_interest_is_homogeneous_and_takeoff_defaults(tmp_path):
    m = PatrolMap.from_folder(write_folder(tmp_path / "m"))
    assert m.interest.tolist() == [[255, 255], [255, 0]]
    assert m.takeoff == (0, 0) and m.cell_size_m == 250 and m.name == "m"


@pytest.mark.parametrize("files, message", [
    (dict(grid="1,1\n1\n"), r"grid file .*grid\.csv is ragged: line 2 has 1 values, the first row has 2"),
    (dict(grid="row,col\n1,1\n"), r"grid file .*grid\.csv: line 1, column 1 holds 'row', which is not a number"),
    (dict(grid=""), r"grid file .*grid\.csv is empty"),
    (dict(grid="1,2\n1,1\n"), r"grid file .*grid\.csv: line 1, column 2 holds 2; the grid holds 0 .* and 1"),
    (dict(grid="0,0\n0,0\n"), r"grid file .*grid\.csv has no flyable cell"),
    (dict(grid=None), r"grid file .*grid\.csv is missing"),
    (dict(interest="255,300\n255,0\n"), r"interest file .*interest\.csv: interest 300 at line 1, column 2 .* outside 0\.\.255"),
    (dict(interest="255,255\n255,7\n"), r"interest file .*interest\.csv: interest 7 at line 2, column 2 .* outside the area"),
    (dict(interest="255,x\n255,0\n"), r"interest file .*interest\.csv: line 1, column 2 holds 'x'"),
    (dict(interest="255,255,0\n255,0,0\n"), r"interest file .*interest\.csv is 2 x 3, the grid .* is 2 x 2"),
    (dict(interest="1,nan\n1,0\n"), r"line 1, column 2 holds 'nan'; use finite numbers"),
    (dict(metadata="{not json"), r"cannot read .*metadata\.json.*JSON object"),
    (dict(metadata="[1, 2]"), r"metadata\.json must hold a JSON object"),
    (dict(metadata={"name": "x"}), r"metadata\.json: 'cell_size_m' must be a positive number"),
    (dict(metadata={"cell_size_m": 500, "takeoff": [1, 1]}), r"metadata\.json 'takeoff': take-off cell \(1, 1\) is not on the area"),
])
def test_bad_folders_name_the_file_and_the_fix(tmp_path, files, message):
    folder = write_folder(tmp_path / "bad", **files)
    with pytest.raises(MapError, match=message):
        PatrolMap.from_folder(folder)


def test_missing_metadata_and_missing_folder(tmp_path):
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "grid.csv").write_text("1\n")
    with pytest.raises(MapError, match=r"map folder .* has no metadata\.json; write one with at least"):
        PatrolMap.from_folder(tmp_path / "m")
    with pytest.raises(MapError, match=r"no map folder at .*nowhere"):
        load_map(tmp_path / "nowhere")
    with pytest.raises(MapError, match=r"no map folder at \./nowhere"):
        load_map("./nowhere")


# ---- named maps ----------------------------------------------------------------------------


def test_named_maps_and_passthrough():
    assert {"etna", "alps"} <= set(list_maps())
    assert maps_dir() == Path(__file__).resolve().parents[1] / "maps"
    etna = load_map("etna")
    assert etna.name == "etna" and etna.folder == maps_dir() / "etna"
    assert load_map(etna) is etna
    assert load_map(str(maps_dir() / "etna")).shape == etna.shape
    with pytest.raises(MapError, match="connectors= and components= apply when reading a map folder"):
        load_map(etna, connectors="transit")


def test_unknown_map_lists_the_known_ones():
    with pytest.raises(MapError, match=r"unknown map 'vesuvio'; known maps: .*alps.*etna.*or give the path"):
        load_map("vesuvio")
    with pytest.raises(MapError, match="a map is a name, a folder path or a PatrolMap, not int"):
        load_map(3)
    with pytest.raises(MapError, match="unknown connectors option 'drop'"):
        load_map("alps", connectors="drop")


def test_maps_folder_override_with_the_environment_variable(tmp_path, monkeypatch):
    write_folder(tmp_path / "tiny")
    (tmp_path / "not-a-map").mkdir()
    monkeypatch.setenv("ETNAPATROL_MAPS", str(tmp_path))
    assert maps_dir() == tmp_path
    assert list_maps() == ["tiny"]
    assert load_map("tiny").n_flyable == 3
    with pytest.raises(MapError, match="unknown map 'etna'; known maps: tiny"):
        load_map("etna")


def test_cell_center_latlon_from_the_anchor():
    m = PatrolMap.from_arrays(PLUS, cell_size_m=1000, metadata={"anchor": {"lat": 0.0, "lon": 0.0}})
    lat, lon = m.cell_center_latlon(0, 0)
    # at the equator 1 degree of latitude is 110,574 m and of longitude 111,319 m (WGS84)
    assert lat == pytest.approx(-500 / 110574, rel=1e-3) and lon == pytest.approx(500 / 111319, rel=1e-3)
    with pytest.raises(MapError, match="has no geographic anchor"):
        PatrolMap.from_arrays(PLUS).cell_center_latlon(0, 0)


def test_copies_and_pickles_stay_validated_and_read_only():
    import copy
    import pickle

    m = load_map("alps", connectors="transit")
    for twin in (pickle.loads(pickle.dumps(m)), copy.deepcopy(m)):
        assert twin.name == m.name and twin.takeoff == m.takeoff
        assert (twin.grid == m.grid).all() and (twin.interest == m.interest).all()
        assert (twin.transit == m.transit).all()
        assert not twin.grid.flags.writeable and not twin.interest.flags.writeable


def test_direct_construction_defaults_the_takeoff():
    m = PatrolMap("direct", PLUS, PLUS * 10.0, np.zeros((3, 3), bool), cell_size_m=np.int64(100))
    assert m.takeoff == (1, 1) and m.cell_size_m == 100.0 and type(m.cell_size_m) is float


def test_the_package_carries_the_shipped_maps_for_a_wheel_install(tmp_path):
    """src/etnapatrol/data/maps is a link to maps/, packaged by pyproject's package-data: an
    installed wheel (no repository beside it) loads the same maps."""
    import etnapatrol

    packaged = Path(etnapatrol.__file__).resolve().parent / "data" / "maps"
    assert packaged.resolve() == maps_dir().resolve()
    assert sorted(p.name for p in packaged.iterdir() if (p / "grid.csv").exists()) == list_maps()
    pyproject = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    assert '"data/maps/*/*"' in pyproject
