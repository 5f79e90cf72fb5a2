"""One mission per drone, committed (issue 20): a classical fleet strategy's patrol written under
results/fleet/ by ``etnapatrol export --drones N``: a QGroundControl ``.plan`` a drone, one
GeoJSON FeatureCollection (one LineString a drone) and a PNG with every path in its own colour.

    python scripts/fleet_missions.py                      # cyclic, Etna, 2 drones, 300 moves
    python scripts/fleet_missions.py --strategy planner --map alps --drones 3 --start 5,5 6,9 7,2

The strategy is a classical one (cyclic by default: every drone on OR-Tools' closed tour, evenly
spaced), since no learned fleet has met its goal yet. The drones start from the take-off cell and
its nearest cells, or from the ``--start`` cells (one a drone). Files are named
``<map>-<strategy>-<N>drones``: ``-drone1.plan``, ``-drone2.plan``, ..., ``.geojson``, ``.png``.
tests/test_fleet_missions.py checks that the committed files are what this writes.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
from pathlib import Path

from etnapatrol.cli import main as etnapatrol
from etnapatrol.fleet.strategies import FLEET_STRATEGIES

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "fleet"


def stem(map_name: str, strategy: str, drones: int) -> str:
    return f"{Path(map_name).name}-{strategy}-{drones}drones"


def export_args(strategy: str, map_name: str, drones: int, moves: int, starts: list[str] | None,
                out: Path) -> list[list[str]]:
    """The two ``etnapatrol export`` commands: the .plan pair (and the PNG), then the GeoJSON."""
    common = ["export", "--drones", str(drones), "--policy", strategy, "--map", map_name, "--moves", str(moves)]
    if starts:
        common += ["--start", *starts]
    base = out / stem(map_name, strategy, drones)
    return [common + ["-o", f"{base}.plan"], common + ["-o", f"{base}.geojson"]]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--strategy", default="partition", choices=[s for s in FLEET_STRATEGIES if s != "random"])
    parser.add_argument("--map", default="etna")
    parser.add_argument("--drones", type=int, default=2)
    parser.add_argument("--moves", type=int, default=300)
    parser.add_argument("--start", nargs="+", metavar="ROW,COL", help="one start cell a drone")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for command in export_args(args.strategy, args.map, args.drones, args.moves, args.start, args.out):
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):
            code = etnapatrol(command)
        print(printed.getvalue().replace(str(ROOT) + "/", ""), end="")
        if code:
            return code
    return 0


if __name__ == "__main__":
    sys.exit(main())
