"""``etnapatrol gridmap`` (make a map folder from an image) and ``etnapatrol maps list|show|generate``."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import numpy as np

from ..problem.maps import COMPONENT_CHOICES, MapError, PatrolMap, list_maps, load_map, maps_dir
from . import UserError, comma_ints, output_file, output_folder


_triple = comma_ints(3, "H,S,V (three integers, e.g. 0,120,150)")


def _latlon(text: str) -> tuple[float, float]:
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not LAT,LON (two numbers, e.g. 37.78,14.955)") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):  # also refuses nan
        raise argparse.ArgumentTypeError(f"{text!r}: latitude must lie in -90..90 and longitude in -180..180 "
                                         f"(degrees, WGS84), e.g. 37.78,14.955")
    return lat, lon


def register(subparsers) -> None:
    """Add ``gridmap`` and ``maps`` (``list``, ``show``) to the ``etnapatrol`` command."""
    g = subparsers.add_parser(
        "gridmap", help="make a map folder from a map image (thesis 4.1.1)",
        description="Make a patrol map folder from any map image with the gridmap pipeline of thesis "
                    "4.1.1: HSV thresholds (cv2.inRange), a median filter, then cells of --cell-size "
                    "metres (eq. 4.1: grid width = ceil(map width / cell size)). A cell is flyable when "
                    "the share of selected pixels in it reaches --fill-threshold. Writes grid.csv, "
                    "interest.csv (from --interest-class, else 255 on every flyable cell), "
                    "metadata.json, a copy of the image and preview.png. OpenCV HSV: H 0..179, S and V "
                    "0..255.")
    g.add_argument("image", type=Path, metavar="IMAGE", help="the map image (PNG, JPEG, ...)")
    g.add_argument("-o", "--out", type=Path, default=None, metavar="DIR", help="the map folder to write")
    g.add_argument("--pick", type=int, nargs="?", const=6, default=None, metavar="K",
                   help="print the image's K main colours (default 6, k-means) with their HSV values and "
                        "pixel shares, to choose --hsv-lower/--hsv-upper from, and stop")
    g.add_argument("--cell-size", type=float, default=500.0, metavar="M", help="cell side in metres (default 500)")
    g.add_argument("--width-m", type=float, metavar="M", help="width of the map frame in metres")
    g.add_argument("--height-m", type=float, metavar="M", help="height of the map frame in metres")
    g.add_argument("--metres-per-pixel", type=float, metavar="M",
                   help="pixel size in metres, instead of --width-m and --height-m")
    g.add_argument("--hsv-lower", type=_triple, action="append", default=None, metavar="H,S,V",
                   help="lower HSV bound of the area's colour; repeat with --hsv-upper for several ranges")
    g.add_argument("--hsv-upper", type=_triple, action="append", default=None, metavar="H,S,V",
                   help="upper HSV bound, paired in order with --hsv-lower")
    g.add_argument("--interest-class", nargs=3, action="append", metavar=("H,S,V", "H,S,V", "LEVEL"),
                   help="a colour class of the interest: lower and upper HSV bounds and its level 0..255 "
                        "(repeat for several classes; a flyable cell takes the class with the most pixels "
                        "in it). Default: 255 on every flyable cell")
    g.add_argument("--fill-threshold", type=float, default=0.5, metavar="F",
                   help="share of selected pixels that makes a cell flyable (default 0.5)")
    g.add_argument("--median", type=int, default=5, metavar="K", help="odd median kernel, 1 = none (default 5)")
    g.add_argument("--roi", type=comma_ints(4, "X0,Y0,X1,Y1 (four pixel coordinates)"), metavar="X0,Y0,X1,Y1",
                   help="pixel box of the map frame in the image (default: the whole image)")
    g.add_argument("--takeoff", type=comma_ints(2, "ROW,COL (two integers)"), metavar="ROW,COL",
                   help="take-off cell (default: the flyable cell nearest the centroid of the area)")
    g.add_argument("--anchor", type=_latlon, metavar="LAT,LON",
                   help="WGS84 latitude, longitude of the frame's NW corner (recorded in metadata.json)")
    g.add_argument("--frame", choices=("local", "utm"), default=None,
                   help="how the image lies on the Earth from --anchor: local = north-up, metres on a plane at "
                        "the anchor (default); utm = a UTM map sheet (grid north of the anchor's UTM zone)")
    g.add_argument("--name", help="map name (default: the folder name)")
    g.add_argument("--components", choices=COMPONENT_CHOICES, default="exclude",
                   help="flyable cells that 8-neighbour moves cannot reach from the main area (the take-off's): "
                        "exclude = keep them as transit cells, in no metric and never a start (default, "
                        "with a warning); largest = drop them from the area; error = refuse the map")
    g.add_argument("--force", action="store_true", help="write into DIR even if it exists (overwrites its files)")
    g.add_argument("--no-preview", action="store_true", help="do not write preview.png")
    g.set_defaults(handler=run_gridmap)

    m = subparsers.add_parser("maps", help="list the shipped maps or show one",
                              description="List the maps under the maps folder ($ETNAPATROL_MAPS or the "
                                          "repository's maps/) or show one.")
    msub = m.add_subparsers(dest="maps_command", metavar="{list,show,generate}", required=True)
    ml = msub.add_parser("list", help="list the maps")
    ml.set_defaults(handler=run_list)
    ms = msub.add_parser("show", help="print a map's grid, interest levels, take-off and provenance")
    ms.add_argument("map", metavar="NAME", help="a map name (see `etnapatrol maps list`) or a map folder")
    ms.add_argument("--connectors", choices=("interest", "transit"), default="interest",
                    help="connector cells as low-interest cells (thesis 5.5, default) or transit cells")
    ms.add_argument("--components", choices=COMPONENT_CHOICES, default=None,
                    help="cells the main area cannot reach: exclude, largest or error (default: the map's "
                         "metadata, else exclude)")
    ms.add_argument("--png", type=Path, metavar="FILE", help="also draw the map into a PNG file")
    ms.set_defaults(handler=run_show)
    mg = msub.add_parser("generate", help="write a map folder drawn from a seed, or a shipped map turned or mirrored",
                         description="Write a map the package did not ship, as a map folder (grid.csv, "
                                     "interest.csv, metadata.json, preview.png): a random area and relevance "
                                     "field from --seed (etnapatrol.problem.mapgen.random_map), or, with "
                                     "--from, a map under one of its 8 symmetries. An unseen map for a "
                                     "general agent (`etnapatrol export --policy general --map DIR`).")
    mg.add_argument("-o", "--out", type=Path, required=True, metavar="DIR", help="the map folder to write")
    mg.add_argument("--seed", type=int, default=0, help="random map: its seed (default 0)")
    mg.add_argument("--shape", type=comma_ints(2, "ROWS,COLS (two integers, e.g. 16,14)"), default=(16, 16),
                    metavar="ROWS,COLS", help="random map: rows and columns (default 16,16)")
    mg.add_argument("--fill", type=float, default=0.6, metavar="F",
                    help="random map: about this share of the cells is flyable (default 0.6)")
    mg.add_argument("--from", dest="source", metavar="MAP", default=None,
                    help="turn or mirror this map (a name or folder) instead of drawing one")
    mg.add_argument("--symmetry", default="rot90", metavar="NAME",
                    help="with --from: identity, rot90, rot180, rot270, mirror, rot90-mirror, rot180-mirror "
                         "or rot270-mirror (default rot90)")
    mg.add_argument("--cell-size", type=float, default=500.0, metavar="M",
                    help="random map: cell side in metres (default 500)")
    mg.add_argument("--anchor", type=_latlon, metavar="LAT,LON",
                    help="WGS84 latitude, longitude of the grid's NW corner, so that missions can be exported")
    mg.add_argument("--name", help="map name (default: the folder name)")
    mg.add_argument("--force", action="store_true", help="write into DIR even if it exists (overwrites its files)")
    mg.set_defaults(handler=run_generate)


# make_map's keyword names, as the flags of `etnapatrol gridmap` that set them
_FLAGS = {"median_ksize": "--median", "fill_threshold": "--fill-threshold", "metres_per_pixel": "--metres-per-pixel",
          "map_width_m": "--width-m", "map_height_m": "--height-m", "cell_size_m": "--cell-size", "roi": "--roi",
          "takeoff": "--takeoff", "anchor": "--anchor"}


def flag_names(message: str) -> str:
    """A library message with make_map's keyword names replaced by the flags the user typed."""
    message = re.sub(r" \((?:CLI: )?--[a-z-]+(?: and --[a-z-]+)?\)", "", message)  # the flags said twice
    return re.sub(r"\b(" + "|".join(_FLAGS) + r")\b", lambda m: _FLAGS[m.group(1)], message)


def run_gridmap(args) -> int:
    from ..problem.gridmap import InterestClass, make_map

    if args.pick is not None:
        return _pick(args.image, args.pick)
    missing = [flag for flag, value in (("-o DIR", args.out), ("--hsv-lower H,S,V", args.hsv_lower),
                                        ("--hsv-upper H,S,V", args.hsv_upper)) if value is None]
    if missing:
        raise UserError(f"gridmap needs {', '.join(missing)}; `etnapatrol gridmap {args.image} --pick` prints "
                        f"the image's main colours with their HSV values to choose the range from")

    _check_new_map_folder(args.out, args.force)

    if len(args.hsv_lower) != len(args.hsv_upper):
        raise MapError(f"give as many --hsv-lower as --hsv-upper (got {len(args.hsv_lower)} and "
                       f"{len(args.hsv_upper)}); they pair in order")
    classes = None
    if args.interest_class:
        classes = []
        for lower, upper, level in args.interest_class:
            try:
                bounds, value = (_triple(lower), _triple(upper)), int(level)
            except (argparse.ArgumentTypeError, ValueError):
                raise MapError(f"--interest-class {lower} {upper} {level}: give two H,S,V triples and an "
                               f"integer level, e.g. --interest-class 0,100,100 10,255,255 255") from None
            classes.append(InterestClass(f"level {value} ({lower} .. {upper})", value, bounds))
    try:
        m = make_map(args.image, args.out, cell_size_m=args.cell_size, map_width_m=args.width_m,
                     map_height_m=args.height_m, metres_per_pixel=args.metres_per_pixel,
                     hsv_ranges=list(zip(args.hsv_lower, args.hsv_upper)), interest_classes=classes,
                     fill_threshold=args.fill_threshold,
                     median_ksize=args.median, roi=args.roi, takeoff=args.takeoff, anchor=args.anchor,
                     name=args.name, preview=not args.no_preview, components=args.components, frame=args.frame,
                     extra_metadata={"provenance": f"made by `etnapatrol gridmap` from {args.image.name}"})
    except MapError as exc:
        raise MapError(flag_names(str(exc))) from None
    print(f"wrote {args.out}: {m.shape[0]} rows x {m.shape[1]} columns of {m.cell_size_m:g} m, "
          f"{m.n_flyable} flyable cells, take-off {m.takeoff}"
          + ("" if args.no_preview else f"; preview {args.out / 'preview.png'}"))
    print(areas_line(m))
    return 0


def _check_new_map_folder(out: Path, force: bool) -> None:
    """``-o DIR`` of a command that writes a map folder: a folder that can be written, new or ``--force``."""
    if out.exists() and not out.is_dir():
        raise MapError(f"{out} is a file, not a map folder; give a new folder with -o")
    output_folder(out, "-o")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise MapError(f"map folder {out} already exists; give a new folder with -o, or add --force "
                       f"to overwrite it (runs cached on that map then no longer match it)")


def run_generate(args) -> int:
    from dataclasses import replace

    from ..problem.mapgen import random_map, symmetry

    _check_new_map_folder(args.out, args.force)
    name = args.name or args.out.resolve().name
    if args.source is not None:
        m = symmetry(load_map(args.source), args.symmetry)
        if args.anchor is not None:
            m = replace(m, metadata={**m.metadata, "anchor": {"corner": "NW", "lat": args.anchor[0],
                                                              "lon": args.anchor[1]}})
        m = replace(m, name=name)
    else:
        m = random_map(args.seed, args.shape, fill=args.fill, name=name, cell_size_m=args.cell_size,
                       anchor=args.anchor)
    m.save(args.out)
    _draw_png(m, args.out / "preview.png")
    print(f"wrote {args.out}: {m.shape[0]} rows x {m.shape[1]} columns of {m.cell_size_m:g} m, "
          f"{m.n_flyable} flyable cells, take-off {m.takeoff}; preview {args.out / 'preview.png'}")
    print(areas_line(m))
    return 0


def areas_line(m: PatrolMap) -> str:
    """One line on the map's 8-connected areas (maps.py, "Reachability")."""
    sizes = m.area_sizes
    if len(sizes) == 1:
        return f"areas        1 area of {sizes[0]} cells under 8-neighbour moves: every cell is reachable"
    lost = int(m.unreachable.sum())
    fate = ("removed from the area" if m.components == "largest"
            else "transit cells: in no metric, never a start")
    return (f"areas        {len(sizes)} areas under 8-neighbour moves, sizes {', '.join(map(str, sizes))}; "
            f"{lost} unreachable cells are {fate} (components={m.components!r})")


def run_list(args) -> int:
    names = list_maps()
    if not names:
        print(f"no maps in {maps_dir()}", file=sys.stderr)
        return 1
    print(f"maps in {maps_dir()}:")
    for name in names:
        try:
            m = load_map(name)
        except MapError as exc:
            print(f"  {name:<10} unreadable: {exc}")
            continue
        title = m.metadata.get("title", "")
        print(f"  {name:<10} {m.shape[0]:>3} x {m.shape[1]:<3} cells of {m.cell_size_m:g} m, "
              f"{m.n_flyable:>4} flyable  {title}")
    return 0


def format_map(m: PatrolMap) -> str:
    """A text picture of a map and its statistics (used by ``maps show``)."""
    flyable = m.interest[m.grid & ~m.transit]
    levels = sorted(set(np.unique(flyable).tolist()))
    symbol = {lv: str(i + 1) for i, lv in enumerate(levels)} if len(levels) <= 9 else {}
    lines = [f"{m.name}: {m.metadata.get('title', '')}".rstrip(": "),
             f"shape        {m.shape[0]} rows x {m.shape[1]} columns, cells of {m.cell_size_m:g} m",
             f"flyable      {m.n_flyable} cells ({int(m.transit.sum())} transit, "
             f"{len(m.connector_cells)} connector)",
             f"take-off     {m.takeoff}"
             + (f" ({m.metadata['takeoff_rule']})" if m.metadata.get("takeoff_rule") else ""),
             areas_line(m)]
    anchor = m.metadata.get("anchor")
    if anchor:
        lines.append(f"anchor       NW corner {anchor['lat']:.4f} N, {anchor['lon']:.4f} E (WGS84)")
    counts = {lv: int((flyable == lv).sum()) for lv in levels}
    lines.append("interest     " + ", ".join(f"{lv:g}: {n} cells" for lv, n in counts.items()))
    lines.append("")
    legend = "  ".join(f"{s}={lv:g}" for lv, s in symbol.items())
    lines.append(f"grid ('.' outside, 't' transit, 'x' unreachable, '@' take-off, {legend or '# flyable'}):")
    header = "     " + "".join(f"{c % 10}" for c in range(m.shape[1]))
    lines.append(header)
    for r in range(m.shape[0]):
        row = []
        for c in range(m.shape[1]):
            if (r, c) == m.takeoff:
                row.append("@")
            elif not m.grid[r, c]:
                row.append(".")
            elif m.unreachable[r, c]:
                row.append("x")
            elif m.transit[r, c]:
                row.append("t")
            else:
                row.append(symbol.get(float(m.interest[r, c]), "#"))
        lines.append(f"{r:>4} " + "".join(row))
    if m.metadata.get("interest_formula"):
        lines += ["", f"interest formula: {m.metadata['interest_formula']}"]
    if m.metadata.get("provenance"):
        lines += ["", f"provenance: {m.metadata['provenance']}"]
    if m.folder is not None:
        lines += ["", f"folder: {m.folder}"]
    return "\n".join(lines)


def run_show(args) -> int:
    if args.png:
        output_file(args.png, "--png")
    m = load_map(args.map, connectors=args.connectors, components=args.components)
    print(format_map(m))
    if args.png:
        _draw_png(m, args.png)
        print(f"\nwrote {args.png}")
    return 0


def _draw_png(m: PatrolMap, png: Path) -> None:
    """The map's cells and interest as a PNG (``maps show --png``, ``maps generate``)."""
    import matplotlib

    from ..problem.gridmap import draw_map

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 6))
    im = draw_map(m, ax)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03, label="interest R_abs0")
    fig.tight_layout()
    try:
        fig.savefig(png, dpi=120, bbox_inches="tight")
    except OSError as exc:
        raise MapError(f"cannot write {png}: {exc}") from exc
    finally:
        plt.close(fig)


def _pick(image: Path, k: int) -> int:
    """``gridmap IMAGE --pick [K]``: the image's main colours, HSV and share, and a range around each."""
    from ..problem.gridmap import main_colours, read_image

    colours = main_colours(read_image(image), k)
    print(f"{image}: {len(colours)} main colours (k-means), largest share first; OpenCV HSV: H 0..179, S and V 0..255")
    print(f"{'share':>6}  {'RGB':<7}  {'H,S,V':<11}  a range around it")
    for c in colours:
        h, sat, val = c["hsv"]
        b, g, r = c["bgr"]
        lower = f"{max(h - 8, 0)},{max(sat - 60, 0)},{max(val - 60, 0)}"
        upper = f"{min(h + 8, 179)},{min(sat + 60, 255)},{min(val + 60, 255)}"
        print(f"{c['share']:6.1%}  #{r:02x}{g:02x}{b:02x}  {f'{h},{sat},{val}':<11}  "
              f"--hsv-lower {lower} --hsv-upper {upper}")
    return 0
