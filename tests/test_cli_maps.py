"""``etnapatrol gridmap`` and ``etnapatrol maps list|show``, through the real command entry point."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from etnapatrol.cli import main
from etnapatrol.cli import maps as cli_maps

MAPS = Path(__file__).resolve().parents[1] / "maps"


def red_image(tmp_path, name="area.png"):
    """60 x 40 px, 10 m/px: cells of 200 m -> 2 rows x 3 columns; red on the left two columns."""
    img = np.full((40, 60, 3), 255, np.uint8)
    img[:, 0:40] = (0, 0, 255)
    path = tmp_path / name
    cv2.imwrite(str(path), img)
    return path


GRIDMAP = ["--cell-size", "200", "--metres-per-pixel", "10", "--hsv-lower", "0,100,100", "--hsv-upper", "10,255,255"]


def test_register_adds_the_commands_to_a_parser():
    parser = argparse.ArgumentParser()
    cli_maps.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["gridmap", "x.png", "-o", "out", "--width-m", "100", "--height-m", "50",
                              "--hsv-lower", "1,2,3", "--hsv-upper", "4,5,6", "--hsv-lower", "170,2,3",
                              "--hsv-upper", "179,5,6", "--takeoff", "2,3", "--fill-threshold", "0.4"])
    assert args.hsv_lower == [(1, 2, 3), (170, 2, 3)] and args.hsv_upper == [(4, 5, 6), (179, 5, 6)]
    assert args.takeoff == (2, 3) and args.fill_threshold == 0.4 and args.median == 5
    assert args.handler is cli_maps.run_gridmap
    assert parser.parse_args(["maps", "show", "etna", "--png", "e.png"]).handler is cli_maps.run_show


def test_gridmap_writes_a_map_folder(tmp_path, capsys):
    out = tmp_path / "mine"
    assert main(["gridmap", str(red_image(tmp_path)), "-o", str(out), *GRIDMAP, "--takeoff", "1,1",
                 "--name", "mine"]) == 0
    assert "wrote" in capsys.readouterr().out
    assert (out / "grid.csv").read_text() == "1,1,0\n1,1,0\n"
    assert (out / "interest.csv").read_text() == "255,255,0\n255,255,0\n"
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["name"] == "mine" and meta["takeoff"] == [1, 1] and meta["cell_size_m"] == 200
    assert cv2.imread(str(out / "preview.png")) is not None
    assert main(["maps", "show", str(out)]) == 0
    assert "2 rows x 3 columns" in capsys.readouterr().out


def test_gridmap_width_and_height_in_metres(tmp_path):
    out = tmp_path / "m"
    args = ["gridmap", str(red_image(tmp_path)), "-o", str(out), "--cell-size", "250", "--width-m", "600",
            "--height-m", "400", "--hsv-lower", "0,100,100", "--hsv-upper", "10,255,255", "--no-preview"]
    assert main(args) == 0
    # eq. 4.1: ceil(600 / 250) = 3 columns, ceil(400 / 250) = 2 rows of 25 x 25 px; red is x < 40 px.
    # Row 0: column 1 holds 15 x 25 red pixels = 0.6. Row 1 has 15 of its 25 pixel rows in the image:
    # column 0 holds 25 x 15 = 0.6, column 1 holds 15 x 15 = 0.36 of its nominal 625 pixels.
    assert (out / "grid.csv").read_text().splitlines() == ["1,1,0", "1,0,0"]
    assert not (out / "preview.png").exists()


RED_HSV = ["--hsv-lower", "0,100,100", "--hsv-upper", "10,255,255"]


@pytest.mark.parametrize("extra, message", [
    (["--hsv-lower", "100,100,100", "--hsv-upper", "130,255,255"], "select no pixel"),
    (RED_HSV + ["--hsv-lower", "170,100,100"], "give as many --hsv-lower as --hsv-upper"),
    (RED_HSV + ["--takeoff", "0,2"], r"take-off cell \(0, 2\) is not on the area"),
    (RED_HSV + ["--fill-threshold", "2"], "--fill-threshold must be in"),
    (RED_HSV + ["--median", "4"], "--median must be an odd integer"),
    (RED_HSV + ["--roi", "0,0,100,100"], "roi 0,0,100,100 is not inside the 60 x 40 pixel image"),
])
def test_gridmap_bad_input_exits_2_with_one_message(tmp_path, capsys, extra, message):
    base = ["gridmap", str(red_image(tmp_path)), "-o", str(tmp_path / "o"), "--cell-size", "200",
            "--metres-per-pixel", "10"]
    assert main(base + extra) == 2
    err = capsys.readouterr().err
    assert err.startswith("etnapatrol gridmap: error:") and "Traceback" not in err
    assert re.search(message, err), err


def test_gridmap_unreadable_image(tmp_path, capsys):
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"\x89PNG not really")
    assert main(["gridmap", str(bad), "-o", str(tmp_path / "o"), *GRIDMAP]) == 2
    assert "cannot read map image" in capsys.readouterr().err


def test_gridmap_malformed_triple_is_an_argparse_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["gridmap", str(red_image(tmp_path)), "-o", "o", "--metres-per-pixel", "10",
              "--hsv-lower", "0,100", "--hsv-upper", "10,255,255"])
    assert exc.value.code == 2
    assert "is not H,S,V" in capsys.readouterr().err


def test_maps_list(capsys):
    assert main(["maps", "list"]) == 0
    out = capsys.readouterr().out
    assert "etna" in out and "16 x 15" in out and "alps" in out and "15 x 16" in out


def test_maps_show_etna_with_png(tmp_path, capsys):
    png = tmp_path / "etna.png"
    assert main(["maps", "show", "etna", "--png", str(png)]) == 0
    out = capsys.readouterr().out
    assert "16 rows x 15 columns, cells of 500 m" in out
    assert "take-off     (14, 7)" in out and "provenance: Stand-in" in out
    assert "1=64  2=128  3=191  4=255" in out
    grid_lines = [line for line in out.splitlines() if line[:5].strip().isdigit() and len(line) == 20]
    assert len(grid_lines) == 16
    assert cv2.imread(str(png)).shape[2] == 3


def test_maps_show_alps_connectors_as_transit(capsys):
    assert main(["maps", "show", "alps", "--connectors", "transit"]) == 0
    out = capsys.readouterr().out
    assert "(4 transit, 4 connector)" in out and "tttt" in out


def test_maps_show_unknown_map_exits_2(capsys):
    assert main(["maps", "show", "vesuvio"]) == 2
    err = capsys.readouterr().err
    assert "unknown map 'vesuvio'; known maps: alps, etna" in err and "Traceback" not in err


def test_gridmap_interest_classes(tmp_path):
    img = np.full((40, 60, 3), 255, np.uint8)
    img[:, 0:20] = (0, 0, 255)      # red: level 255
    img[:, 20:40] = (255, 0, 0)     # blue: level 64
    path = tmp_path / "two.png"
    cv2.imwrite(str(path), img)
    out = tmp_path / "two"
    assert main(["gridmap", str(path), "-o", str(out), "--cell-size", "200", "--metres-per-pixel", "10",
                 "--hsv-lower", "0,100,100", "--hsv-upper", "10,255,255",
                 "--hsv-lower", "110,100,100", "--hsv-upper", "130,255,255",
                 "--interest-class", "0,100,100", "10,255,255", "255",
                 "--interest-class", "110,100,100", "130,255,255", "64", "--no-preview"]) == 0
    assert (out / "interest.csv").read_text() == "255,64,0\n255,64,0\n"


def test_gridmap_bad_interest_class(tmp_path, capsys):
    assert main(["gridmap", str(red_image(tmp_path)), "-o", str(tmp_path / "o"), *GRIDMAP,
                 "--interest-class", "0,100,100", "10,255,255", "high"]) == 2
    assert "give two H,S,V triples and an integer level" in capsys.readouterr().err


def test_gridmap_on_the_etna_image_reproduces_the_committed_grid(tmp_path):
    # The README's command, plus the map frame's pixel box in the committed image.
    meta = json.loads((MAPS / "etna" / "metadata.json").read_text())
    roi = ",".join(str(v) for v in meta["pipeline"]["roi"])
    out = tmp_path / "etna-again"
    assert main(["gridmap", str(MAPS / "etna" / "source.png"), "--cell-size", "500", "--width-m", "7400",
                 "--height-m", "7900", "--hsv-lower", "0,110,165", "--hsv-upper", "14,255,255", "--roi", roi,
                 "--anchor", "37.78,14.955", "--no-preview", "-o", str(out)]) == 0
    assert (out / "grid.csv").read_bytes() == (MAPS / "etna" / "grid.csv").read_bytes()


def test_gridmap_pick_prints_the_images_main_colours_with_their_hsv(tmp_path, capsys):
    """Half red, three tenths blue, a fifth white: three colours, their OpenCV HSV, their shares."""
    from etnapatrol.problem.gridmap import main_colours

    img = np.zeros((100, 100, 3), np.uint8)
    img[:50] = (0, 0, 255)        # BGR red: HSV 0,255,255
    img[50:80] = (255, 0, 0)      # blue: HSV 120,255,255
    img[80:] = (255, 255, 255)    # white: HSV 0,0,255
    expected = [((0, 0, 255), 0.5), ((255, 0, 0), 0.3), ((255, 255, 255), 0.2)]
    colours = main_colours(img, 3)
    assert [(c["bgr"], round(c["share"], 3)) for c in colours] == expected
    for c in colours:   # the HSV printed is OpenCV's own conversion of the colour
        assert c["hsv"] == tuple(int(v) for v in cv2.cvtColor(np.uint8([[c["bgr"]]]), cv2.COLOR_BGR2HSV)[0, 0])
    assert [c["hsv"] for c in colours] == [(0, 255, 255), (120, 255, 255), (0, 0, 255)]
    image = tmp_path / "three.png"
    cv2.imwrite(str(image), img)
    assert main(["gridmap", str(image), "--pick", "3"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[2].split()[:3] == ["50.0%", "#ff0000", "0,255,255"] and "--hsv-lower 0,195,195" in out[2]
    assert out[3].split()[:3] == ["30.0%", "#0000ff", "120,255,255"]
    assert not (tmp_path / "three").exists()
    # without --pick, the folder and the range are needed, and the message points to --pick
    assert main(["gridmap", str(image)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs -o DIR, --hsv-lower H,S,V, --hsv-upper H,S,V" in err[0] and "--pick" in err[0]
    assert main(["gridmap", str(image), "--pick", "0"]) == 2
    assert "from 1 to 32" in capsys.readouterr().err
