"""The README's table of the patrol agent against the classical policies, from the JSON files that
`etnapatrol evaluate RUN --json` and `etnapatrol baselines --json` write (results/patrol/).

    python scripts/patrol_table.py [--dir results/patrol] [--seeds 0,1,2,3,4] [--variant firstmax]

``--variant V`` reads ``<map>_V_seed<S>.json`` and ``baselines_<map>_V.json`` instead: the
earlier patrol agents, beside the classical policies on their own law (``thesislaw``: the
thesis' law and a discount of 0.95; ``firstmax``: first visit = r_max, discount 0.95, Etna only;
``80ep``: first visit = r_max, discount 0.98, 80 episodes at quick, no action mask). The default
files are the patrol preset as it is (the same with 160 episodes and a greedy choice among legal
moves, ``mask_illegal``).

Agent rows: mean over the training seeds with a 95% Student-t interval over the seed means, and
the per-seed means; classical rows: mean with the 95% bootstrap interval over their 20 episodes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from etnapatrol.measures.evaluation import seed_interval

METRICS = (("kappa", 3), ("t_eff", 1), ("weighted_idleness", 1), ("stuck_steps", 1))


def _agent_row(files: list[Path], label: str) -> list[str]:
    data = [json.loads(f.read_text()) for f in files]
    cells = [f"{label} ({len(files)} seeds)"]
    for metric, digits in METRICS:
        means = np.array([d["summary"][metric]["mean"] for d in data])
        low, high = seed_interval(means)
        per_seed = ", ".join(f"{m:.{digits}f}" for m in means)
        cells.append(f"{means.mean():.{digits}f} [{low:.{digits}f}, {high:.{digits}f}] ({per_seed})")
    return cells


def _baseline_rows(path: Path) -> list[list[str]]:
    rows = []
    for name, result in json.loads(path.read_text()).items():
        if "summary" not in result:
            continue
        cells = [name]
        for metric, digits in METRICS:
            s = result["summary"].get(metric)
            cells.append("" if s is None else f"{s['mean']:.{digits}f} [{s['ci_low']:.{digits}f}, {s['ci_high']:.{digits}f}]")
        rows.append(cells)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", default="results/patrol")
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument("--variant", default="", help="file-name part of a variant (e.g. firstmax)")
    args = parser.parse_args()
    tag = f"_{args.variant}" if args.variant else ""
    folder = Path(args.dir)
    seeds = [int(s) for s in args.seeds.split(",")]
    for map_name in ("etna", "alps"):
        if not (folder / f"baselines_{map_name}{tag}.json").exists():
            continue
        print(f"\n{map_name}, interest relevance, 20 greedy episodes of 300 moves (seeds 0..19)\n")
        print("| policy | kappa | T_eff | weighted idleness | stuck steps |")
        print("|---|---|---|---|---|")
        rows = []
        for which, label in (("", "patrol DDQN, evaluation-selected weights"), ("_last", "patrol DDQN, last weights")):
            files = [folder / f"{map_name}{tag}_seed{s}{which}.json" for s in seeds]
            files = [f for f in files if f.exists()]
            if files:
                rows.append(_agent_row(files, label))
        rows += _baseline_rows(folder / f"baselines_{map_name}{tag}.json")
        for row in rows:
            print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
