"""The classical rows of results/patrol/: every ``baselines_<map>[_<variant>].json`` again, by the
``etnapatrol baselines`` command that wrote it (20 episodes x 300 moves, interest relevance).

    python scripts/patrol_baselines.py            # all seven files, about a minute
    python scripts/patrol_baselines.py --check    # only say which files differ (wall times aside)

The files differ only in the reward law, which the episodes' ``return`` reads (the classical
policies fly alike under every law, except greedy, which follows the reward): the patrol preset's
law (``etnapatrol.runs.config.preset_law("patrol")``: the relevance reward, r_max for a first
visit) beside the patrol agents and their ``80ep`` and ``firstmax`` variants, the thesis' own law
beside the ``thesislaw`` variant.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
from pathlib import Path

from etnapatrol.cli import main as etnapatrol
from etnapatrol.runs.config import preset_law_args

ROOT = Path(__file__).resolve().parents[1]
FOLDER = ROOT / "results" / "patrol"
PATROL_LAW = preset_law_args("patrol")  # the patrol preset's reward law as --set arguments
#: file -> the baselines command's arguments that made it
FILES = {
    "baselines_etna.json": ("--map", "etna", *PATROL_LAW),
    "baselines_alps.json": ("--map", "alps", *PATROL_LAW),
    "baselines_etna_80ep.json": ("--map", "etna", *PATROL_LAW),
    "baselines_alps_80ep.json": ("--map", "alps", *PATROL_LAW),
    "baselines_etna_firstmax.json": ("--map", "etna", *PATROL_LAW),
    "baselines_etna_thesislaw.json": ("--map", "etna"),
    "baselines_alps_thesislaw.json": ("--map", "alps"),
}


def _comparable(path: Path) -> dict:
    """The file's results without the wall times (which follow the machine's load)."""
    data = json.loads(path.read_text())
    return {k: {f: v for f, v in r.items() if f != "wall_time_s"} for k, r in data.items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if a file differs")
    args = parser.parse_args(argv)
    differ = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, options in FILES.items():
            out = Path(tmp) / name
            with contextlib.redirect_stdout(io.StringIO()):
                code = etnapatrol(["baselines", *options, "--json", str(out)])
            if code:
                return code
            target = FOLDER / name
            same = target.is_file() and _comparable(out) == _comparable(target)
            print(f"{name}: {'unchanged' if same else 'differs' if args.check else 'written'}")
            if not same:
                differ.append(name)
                if not args.check:
                    target.write_text(out.read_text())
    return 1 if args.check and differ else 0


if __name__ == "__main__":
    sys.exit(main())
