"""The gridmap pipeline (thesis 4.1.1, eq. 4.1) on hand-made images with known grids, and the
proof that the committed map CSVs are exactly what the pipeline makes from the committed images."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from etnapatrol.problem.gridmap import (
    InterestClass, InterestFeature, cell_edges, compute_gridmap, grid_shape, hsv_mask, make_map,
    read_image, remake_map,
)
from etnapatrol.problem.maps import MapError, load_map

MAPS = Path(__file__).resolve().parents[1] / "maps"

# BGR colours and HSV ranges that select them (OpenCV HSV: H 0..179).
RED, BLUE, GREEN, WHITE, BLACK = (0, 0, 255), (255, 0, 0), (0, 255, 0), (255, 255, 255), (0, 0, 0)
RED_HSV = ((0, 100, 100), (10, 255, 255))
BLUE_HSV = ((110, 100, 100), (130, 255, 255))
GREEN_HSV = ((50, 100, 100), (70, 255, 255))


def blank(h, w, colour=WHITE):
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = colour
    return img


# ---- eq. 4.1 -------------------------------------------------------------------------------


@pytest.mark.parametrize("width, height, cell, expected", [
    (7400, 7900, 500, (16, 15)),    # the Etna frame: ceil(15.8) rows, ceil(14.8) columns
    (7500, 8000, 500, (16, 15)),    # exact multiples are not rounded up
    (7501, 8000, 500, (16, 16)),    # one metre more is one more column
    (1.1, 0.3, 0.1, (3, 11)),       # float ratios 10.999.../11.000...2 give 11, not 12
    (100, 70, 20, (4, 5)),
])
def test_grid_shape_is_ceil_of_extent_over_cell(width, height, cell, expected):
    assert grid_shape(width, height, cell) == expected


def test_grid_shape_rejects_non_positive_sizes():
    with pytest.raises(MapError, match="cell size must be a positive number"):
        grid_shape(100, 100, 0)


def test_cell_edges_round_half_up():
    # 7.5 px per cell: edges 0, 7.5, 15, 22.5 -> 0, 8, 15, 23
    assert cell_edges(3, 7.5).tolist() == [0, 8, 15, 23]


# ---- cells ---------------------------------------------------------------------------------


def test_known_grid_on_a_hand_made_image():
    # 100 x 70 px at 1 m/px, cells of 20 m: 4 rows (ceil 3.5) x 5 columns.
    img = blank(70, 100)
    img[0:40, 0:60] = RED      # cells (0..1, 0..2) fully red
    img[40:50, 80:100] = RED   # half of cell (2, 4)
    res = compute_gridmap(img, cell_size_m=20, metres_per_pixel=1.0, hsv_ranges=RED_HSV, median_ksize=1)
    expected = np.zeros((4, 5), int)
    expected[0:2, 0:3] = 1
    expected[2, 4] = 1         # share 0.5 reaches the default threshold 0.5
    assert res.grid.astype(int).tolist() == expected.tolist()
    assert res.fill[2, 4] == 0.5
    assert res.interest.tolist() == (expected * 255).tolist()  # homogeneous without classes


def test_fill_threshold_edges():
    img = blank(20, 40)
    img[:, 0:10] = RED           # cell 0: 10 of 20 columns = 0.5
    img[:, 20:29] = RED          # cell 1: 9 of 20 columns = 0.45
    kw = dict(cell_size_m=20, metres_per_pixel=1.0, hsv_ranges=RED_HSV, median_ksize=1)
    assert compute_gridmap(img, fill_threshold=0.5, **kw).grid.tolist() == [[True, False]]
    assert compute_gridmap(img, fill_threshold=0.45, **kw).grid.tolist() == [[True, True]]
    with pytest.raises(MapError, match="no cell .* is flyable.*0.50.*fill_threshold 0.51"):
        compute_gridmap(img, fill_threshold=0.51, **kw)
    for bad in (0, 1.5, "0.5"):
        with pytest.raises(MapError, match="fill_threshold must be in"):
            compute_gridmap(img, fill_threshold=bad, **kw)


def test_partial_last_row_counts_the_part_beyond_the_image_as_outside():
    # 30 px high at 1 m/px with 20 m cells: 2 rows, the second only 10 px inside the image.
    img = blank(30, 20, RED)
    kw = dict(cell_size_m=20, metres_per_pixel=1.0, hsv_ranges=RED_HSV, median_ksize=1)
    res = compute_gridmap(img, **kw)
    assert res.fill[:, 0].tolist() == [1.0, 0.5]
    assert res.grid[:, 0].tolist() == [True, True]
    assert compute_gridmap(img, fill_threshold=0.6, **kw).grid[:, 0].tolist() == [True, False]


def test_map_size_in_metres_sets_the_pixel_size():
    # 50 x 50 px covering 1000 m x 500 m: 20 m/px across, 10 m/px down; 250 m cells -> 2 x 4.
    img = blank(50, 50)
    img[:, 0:13] = RED     # 260 m: column 0 fully, 10 m of column 1
    res = compute_gridmap(img, cell_size_m=250, map_width_m=1000, map_height_m=500, hsv_ranges=RED_HSV,
                          median_ksize=1)
    assert res.grid.shape == (2, 4)
    assert res.metres_per_pixel == (20.0, 10.0)
    assert res.grid.astype(int).tolist() == [[1, 0, 0, 0], [1, 0, 0, 0]]


def test_median_filter_fills_noise_holes_and_drops_specks():
    img = blank(40, 40)
    img[0:20, 0:20] = RED
    rng = np.random.default_rng(0)
    holes = rng.integers(2, 18, size=(25, 2))
    img[holes[:, 0], holes[:, 1]] = BLACK      # pepper inside the red cell
    img[30, 30] = RED                          # a lone red speck outside
    raw = hsv_mask(img, RED_HSV, median_ksize=1)
    filtered = hsv_mask(img, RED_HSV, median_ksize=5)
    assert raw[0:20, 0:20].min() == 0 and raw[30, 30] == 255
    assert filtered[2:18, 2:18].min() == 255 and filtered[30, 30] == 0


def test_several_hsv_ranges_select_a_hue_that_wraps_around_red():
    img = blank(10, 20)
    img[:, 0:10] = cv2.cvtColor(np.uint8([[[176, 255, 255]]]), cv2.COLOR_HSV2BGR)[0, 0]
    img[:, 10:20] = cv2.cvtColor(np.uint8([[[3, 255, 255]]]), cv2.COLOR_HSV2BGR)[0, 0]
    kw = dict(cell_size_m=10, metres_per_pixel=1.0, median_ksize=1)
    assert compute_gridmap(img, hsv_ranges=[((0, 100, 100), (10, 255, 255))], **kw).grid.tolist() == [[False, True]]
    both = [((0, 100, 100), (10, 255, 255)), ((170, 100, 100), (179, 255, 255))]
    assert compute_gridmap(img, hsv_ranges=both, **kw).grid.tolist() == [[True, True]]


def test_roi_crops_the_map_frame_out_of_the_image():
    img = blank(30, 50)
    img[5:25, 10:30] = RED    # a 20 x 20 frame, all red
    img[0:5, 40:50] = RED     # a legend swatch outside the frame
    res = compute_gridmap(img, cell_size_m=10, metres_per_pixel=1.0, hsv_ranges=RED_HSV, median_ksize=1,
                          roi=(10, 5, 30, 25))
    assert res.grid.tolist() == [[True, True], [True, True]]
    with pytest.raises(MapError, match="roi 10,5,60,25 is not inside the 50 x 30 pixel image"):
        compute_gridmap(img, cell_size_m=10, metres_per_pixel=1.0, hsv_ranges=RED_HSV, roi=(10, 5, 60, 25))


# ---- interest ------------------------------------------------------------------------------


def test_interest_classes_majority_ties_max_and_connectors():
    # 1 row x 4 cells of 10 x 10 px.
    img = blank(10, 40)
    img[:, 0:10] = RED                  # cell 0: all red
    img[:, 10:16], img[:, 16:20] = RED, BLUE   # cell 1: 60 red, 40 blue -> majority red
    img[:, 20:25], img[:, 25:30] = RED, BLUE   # cell 2: a tie -> the higher level
    img[:, 30:40] = GREEN               # cell 3: connector class only
    classes = [InterestClass("red", 64, RED_HSV), InterestClass("blue", 255, BLUE_HSV),
               InterestClass("green", 16, GREEN_HSV, connector=True)]
    area = [RED_HSV, BLUE_HSV, GREEN_HSV]
    kw = dict(cell_size_m=10, metres_per_pixel=1.0, hsv_ranges=area, median_ksize=1, interest_classes=classes)
    res = compute_gridmap(img, **kw)
    assert res.interest.tolist() == [[64, 64, 255, 16]]
    assert res.connectors.tolist() == [[False, False, False, True]]
    res_max = compute_gridmap(img, interest_aggregation="max", **kw)
    assert res_max.interest.tolist() == [[64, 255, 255, 16]]
    with pytest.raises(MapError, match="interest_aggregation must be"):
        compute_gridmap(img, interest_aggregation="mean", **kw)


def test_flyable_cell_without_class_pixels_gets_the_unclassified_level():
    img = blank(10, 20)
    img[:, 0:10] = RED
    img[:, 10:20] = BLUE     # part of the area, but in no interest class
    classes = [InterestClass("red", 200, RED_HSV), InterestClass("red-dark", 100, ((0, 100, 20), (10, 255, 60)))]
    kw = dict(cell_size_m=10, metres_per_pixel=1.0, hsv_ranges=[RED_HSV, BLUE_HSV], median_ksize=1,
              interest_classes=classes)
    assert compute_gridmap(img, **kw).interest.tolist() == [[200, 100]]   # default: lowest class level
    assert compute_gridmap(img, unclassified_level=7, **kw).interest.tolist() == [[200, 7]]


def test_interest_features_formula_by_hand():
    # 20 x 20 px at 20 m/px = 400 m x 400 m, cells of 100 m (5 px): 4 x 4 cells, all area (red)
    # but for one blue feature pixel at (2, 2), whose centre (50 m, 50 m) is the centre of cell (0, 0),
    # and one green feature pixel at (17, 17), the centre of cell (3, 3).
    img = blank(20, 20, RED)
    img[2, 2] = BLUE
    img[17, 17] = GREEN
    features = [InterestFeature("blue", BLUE_HSV, weight=1.0, length_m=200.0),
                InterestFeature("green", GREEN_HSV, weight=0.5, length_m=200.0)]
    res = compute_gridmap(img, cell_size_m=100, metres_per_pixel=20.0, hsv_ranges=RED_HSV, median_ksize=1,
                          interest_features=features)
    assert res.grid.all()
    d_blue = res.feature_distance_m["blue"]
    assert d_blue[0, 0] == 0 and d_blue[0, 1] == 100 and d_blue[1, 1] == pytest.approx(100 * math.sqrt(2))
    # score = max(exp(-d_blue / 200), 0.5 exp(-d_green / 200)); level = (64, 128, 191, 255)[floor(4 score)]
    # (0,0): 1 -> 255; (0,1): e^-0.5 = 0.61 -> 191; (1,1): e^-0.71 = 0.49 -> 128; (0,2): e^-1 = 0.37 -> 128;
    # (2,2): e^-1.41 = 0.243 vs 0.5 e^-0.71 = 0.247 -> 64 (just below 0.25); (3,3): 0.5 -> 191;
    # (3,2): e^-1.80 = 0.165 vs 0.5 e^-0.5 = 0.303 -> 128 (the green term wins); (0,3): e^-1.5 = 0.22 -> 64.
    assert res.interest[0, 0] == 255 and res.interest[0, 1] == 191 and res.interest[1, 1] == 128
    assert res.interest[0, 2] == 128 and res.interest[2, 2] == 64 and res.interest[3, 3] == 191
    assert res.interest[3, 2] == 128
    assert res.interest[0, 3] == 64 and res.interest[3, 0] == 64
    assert res.score[3, 3] == pytest.approx(0.5)


def test_interest_is_zero_outside_the_area():
    img = blank(10, 20)
    img[:, 0:10] = RED
    img[0, 15] = BLUE   # a feature outside the area still sets the interest nearby, but only on the area
    res = compute_gridmap(img, cell_size_m=10, metres_per_pixel=1.0, hsv_ranges=RED_HSV, median_ksize=1,
                          interest_features=[InterestFeature("blue", BLUE_HSV)])
    assert res.interest.tolist() == [[255, 0]]


def test_feature_that_selects_nothing_is_an_error():
    img = blank(10, 10, RED)
    with pytest.raises(MapError, match="interest feature 'crater' selects no pixel"):
        compute_gridmap(img, cell_size_m=10, metres_per_pixel=1.0, hsv_ranges=RED_HSV,
                        interest_features=[InterestFeature("crater", BLUE_HSV)])


# ---- bad input -----------------------------------------------------------------------------


def test_unreadable_and_missing_images(tmp_path):
    bad = tmp_path / "map.png"
    bad.write_text("not an image")
    with pytest.raises(MapError, match=r"cannot read map image .*map\.png.*PNG, JPEG"):
        read_image(bad)
    with pytest.raises(MapError, match=r"map image .*nothere\.png does not exist"):
        read_image(tmp_path / "nothere.png")


def test_thresholds_that_select_nothing_name_the_image_and_the_fix(tmp_path):
    path = tmp_path / "white.png"
    cv2.imwrite(str(path), blank(20, 20))
    with pytest.raises(MapError, match=r"select no pixel of .*white\.png.*widen the HSV range"):
        make_map(path, tmp_path / "out", cell_size_m=10, metres_per_pixel=1.0, hsv_ranges=RED_HSV)


@pytest.mark.parametrize("ranges, message", [
    (((0, 0, 0), (200, 255, 255)), "H bounds 0..200 are outside 0..179"),
    (((20, 0, 0), (10, 255, 255)), "lower H 20 is above upper H 10"),
    (((0, 0), (10, 255)), "pairs of H,S,V triples"),
    ([], "hsv_ranges is empty"),
])
def test_bad_hsv_ranges(ranges, message):
    with pytest.raises(MapError, match=message):
        compute_gridmap(blank(10, 10, RED), cell_size_m=10, metres_per_pixel=1.0, hsv_ranges=ranges)


def test_bad_sizes_and_kernels():
    img = blank(10, 10, RED)
    with pytest.raises(MapError, match="median_ksize must be an odd integer"):
        compute_gridmap(img, cell_size_m=10, metres_per_pixel=1.0, hsv_ranges=RED_HSV, median_ksize=4)
    with pytest.raises(MapError, match="either metres_per_pixel or map_width_m"):
        compute_gridmap(img, cell_size_m=10, metres_per_pixel=1.0, map_width_m=10, hsv_ranges=RED_HSV)
    with pytest.raises(MapError, match="give the map's size in metres"):
        compute_gridmap(img, cell_size_m=10, map_width_m=10, hsv_ranges=RED_HSV)
    with pytest.raises(MapError, match="give interest_classes or interest_features, not both"):
        compute_gridmap(img, cell_size_m=10, metres_per_pixel=1.0, hsv_ranges=RED_HSV,
                        interest_classes=[InterestClass("r", 1, RED_HSV)],
                        interest_features=[InterestFeature("r", RED_HSV)])


# ---- map folders ---------------------------------------------------------------------------


def test_make_map_writes_a_complete_folder(tmp_path):
    img = blank(40, 60)
    img[0:40, 0:40] = RED
    path = tmp_path / "img.png"
    cv2.imwrite(str(path), img)
    out = tmp_path / "mymap"
    m = make_map(path, out, cell_size_m=200, metres_per_pixel=10.0, hsv_ranges=RED_HSV, median_ksize=3,
                 anchor=(46.0, 9.0), extra_metadata={"provenance": "test"})
    assert sorted(p.name for p in out.iterdir()) == ["grid.csv", "interest.csv", "metadata.json",
                                                    "preview.png", "source.png"]
    assert (out / "grid.csv").read_text() == "1,1,0\n1,1,0\n"
    assert (out / "interest.csv").read_text() == "255,255,0\n255,255,0\n"
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["name"] == "mymap" and meta["cell_size_m"] == 200 and meta["shape"] == [2, 3]
    assert meta["extent_m"] == {"width": 600.0, "height": 400.0}
    assert meta["anchor"]["lat"] == 46.0 and "WGS84" in meta["anchor"]["crs"]
    assert meta["pipeline"]["median_ksize"] == 3 and meta["pipeline"]["fill_threshold"] == 0.5
    assert meta["provenance"] == "test"
    assert m.shape == (2, 3) and m.n_flyable == 4 and m.folder == out
    assert m.takeoff == (0, 0)   # the centroid (0.5, 0.5) is equally near all four; the first wins
    assert read_image(out / "preview.png").shape[2] == 3


def test_make_map_takeoff_given_named_and_off_the_area(tmp_path):
    img = blank(20, 30)
    img[:, 0:20] = RED
    path = tmp_path / "img.png"
    cv2.imwrite(str(path), img)
    kw = dict(cell_size_m=10, metres_per_pixel=1.0, hsv_ranges=RED_HSV, median_ksize=1, preview=False)
    assert make_map(path, tmp_path / "a", takeoff=(1, 1), **kw).takeoff == (1, 1)
    with pytest.raises(MapError, match=r"take-off cell \(0, 2\) is not on the area.*nearest flyable cell is \(0, 1\)"):
        make_map(path, tmp_path / "b", takeoff=(0, 2), **kw)
    with pytest.raises(MapError, match=r"take-off cell \(5, 0\) is off the grid of 2 rows x 3 columns"):
        make_map(path, tmp_path / "c", takeoff=(5, 0), **kw)
    # a place 25 m east, 5 m south of the NW corner lies in the non-flyable cell (0, 2): nearest is (0, 1)
    from etnapatrol.problem.maps import metres_to_latlon
    lat, lon = metres_to_latlon(46.0, 9.0, 25.0, 5.0)
    m = make_map(path, tmp_path / "d", takeoff="hut", anchor=(46.0, 9.0),
                 places=[{"name": "hut", "lat": lat, "lon": lon}], **kw)
    assert m.takeoff == (0, 1)
    assert m.metadata["places"][0]["cell"] == [0, 2]
    with pytest.raises(MapError, match="take-off place 'inn' is not among the map's places"):
        make_map(path, tmp_path / "e", takeoff="inn", anchor=(46.0, 9.0),
                 places=[{"name": "hut", "lat": lat, "lon": lon}], **kw)


# ---- the committed maps --------------------------------------------------------------------


@pytest.mark.parametrize("name", ["etna", "alps"])
def test_committed_csvs_are_what_the_pipeline_makes_from_the_committed_image(name, tmp_path):
    folder = MAPS / name
    remade = remake_map(folder, tmp_path / name)
    for file in ("grid.csv", "interest.csv"):
        assert (tmp_path / name / file).read_bytes() == (folder / file).read_bytes(), file
    committed = json.loads((folder / "metadata.json").read_text())
    again = json.loads((tmp_path / name / "metadata.json").read_text())
    for key in ("shape", "n_flyable", "takeoff", "connector_cells", "places", "pipeline"):
        assert again[key] == committed[key], key
    assert remade.takeoff == tuple(committed["takeoff"])


def test_etna_map_matches_the_thesis_size_and_has_concavities():
    m = load_map("etna")
    assert m.shape == (16, 15)             # thesis 4.1.1: 15 pixels wide, 16 high
    assert m.cell_size_m == 500
    assert 150 <= m.n_flyable <= 190
    assert set(np.unique(m.interest[m.grid])) == {64, 128, 191, 255}
    assert (m.interest[~m.grid] == 0).all()
    # an irregular boundary: some row holds flyable cells on both sides of a non-flyable one
    def has_gap(line):
        cells = np.flatnonzero(line)
        return cells.size > 0 and cells.size < cells[-1] - cells[0] + 1

    assert any(has_gap(m.grid[r]) for r in range(16))
    # one area (8-connected moves)
    assert cv2.connectedComponents(m.grid.astype(np.uint8), connectivity=8)[0] - 1 == 1


def test_etna_interest_peaks_at_the_summit_craters():
    m = load_map("etna")
    crater_cells = {tuple(p["cell"]) for p in m.metadata["places"] if p["kind"] == "crater"}
    assert all(m.interest[c] == 255 for c in crater_cells)
    assert m.metadata["interest_formula"].startswith("score = max(")
    lat, lon = m.cell_center_latlon(6, 6)
    assert lat == pytest.approx(37.75, abs=0.01) and lon == pytest.approx(14.99, abs=0.01)


def test_alps_has_a_disconnected_area_joined_by_connectors():
    m = load_map("alps")
    assert m.shape == (15, 16)
    assert 120 <= m.n_flyable <= 190
    connectors = np.zeros(m.shape, bool)
    for rc in m.connector_cells:
        connectors[rc] = True
    assert connectors.sum() >= 2
    assert set(m.interest[connectors]) == {16}
    assert set(np.unique(m.interest[m.grid & ~connectors])) == {64, 128, 191, 255}

    def n_components(mask):
        return cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)[0] - 1

    assert n_components(m.grid) == 1                 # thesis 5.5 workaround: joined by the connectors
    assert n_components(m.grid & ~connectors) == 2   # without them, two areas
    transit = load_map("alps", connectors="transit")
    assert (transit.transit == connectors).all()
    assert (transit.interest[connectors] == 0).all() and transit.n_flyable == m.n_flyable
    assert (transit.relevance("homogeneous")[connectors] == 0).all()


def test_interest_classes_as_pairs_and_connectors_through_a_folder(tmp_path):
    # Two red areas joined by a green corridor cell: 1 row x 3 cells of 10 px.
    img = blank(10, 30)
    img[:, 0:10], img[:, 10:20], img[:, 20:30] = RED, GREEN, RED
    path = tmp_path / "img.png"
    cv2.imwrite(str(path), img)
    classes = [(RED_HSV, 200), InterestClass("corridor", 10, GREEN_HSV, connector=True)]
    m = make_map(path, tmp_path / "m", cell_size_m=10, metres_per_pixel=1.0, hsv_ranges=[RED_HSV, GREEN_HSV],
                 median_ksize=1, interest_classes=classes, preview=False)
    assert m.interest.tolist() == [[200, 10, 200]] and m.connector_cells == [(0, 1)]
    meta = json.loads((tmp_path / "m" / "metadata.json").read_text())
    assert meta["connector_cells"] == [[0, 1]]
    assert meta["pipeline"]["interest_classes"][0]["label"] == "level 200"
    transit = load_map(tmp_path / "m", connectors="transit")
    assert transit.transit.tolist() == [[False, True, False]] and transit.interest.tolist() == [[200, 0, 200]]
    # and the folder's own metadata reproduces it
    remake_map(tmp_path / "m", tmp_path / "again")
    assert (tmp_path / "again" / "interest.csv").read_text() == "200,10,200\n"


def test_remake_needs_pipeline_parameters(tmp_path):
    (tmp_path / "metadata.json").write_text('{"cell_size_m": 500}')
    with pytest.raises(MapError, match="has no 'pipeline' parameters"):
        remake_map(tmp_path, tmp_path / "out")


def test_the_etna_thresholds_matter():
    # The stand-in image has terrain of similar hue around the area: a looser saturation and
    # brightness bound selects it and adds cells that are not part of the monitoring area.
    p = json.loads((MAPS / "etna" / "metadata.json").read_text())["pipeline"]
    image = read_image(MAPS / "etna" / "source.png")
    kw = dict(cell_size_m=500, map_width_m=p["map_width_m"], map_height_m=p["map_height_m"], roi=p["roi"])
    committed = compute_gridmap(image, hsv_ranges=p["hsv_ranges"], **kw)
    loose = compute_gridmap(image, hsv_ranges=[((0, 40, 60), (25, 255, 255))], **kw)
    assert committed.grid.sum() == load_map("etna").n_flyable
    assert loose.grid.sum() >= committed.grid.sum() + 15
    assert (loose.grid | committed.grid).sum() == loose.grid.sum()   # a superset
