"""Test the committed kept weights (results/weights/*.pt) under every protocol and start reading,
into their runs' records (issue 18): runs whose weights are gone (the quick budget's) still get
the thesis' own test where their best weights were kept.

    python scripts/kept_evaluations.py          # then: python scripts/thesis_tables.py

For each kept file: its run's record (by the hash the file names); a check that the kept weights
are the record's (the greedy test from random starts, recomputed from the file, must equal the
one the record holds, episode by episode); then every reading of
:func:`etnapatrol.study.readings.reading_evaluations`, written into the record's derived/ folder.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"

from etnapatrol.measures.evaluation import evaluate_policy  # noqa: E402
from etnapatrol.study import load_kept_policy  # noqa: E402
from etnapatrol.study.analysis import evaluate_runs  # noqa: E402
from etnapatrol.study.readings import reading_evaluations  # noqa: E402
from etnapatrol.study.run_records import RecordMissingError, open_record  # noqa: E402


def main() -> int:
    failed = 0
    for path in sorted((RESULTS / "weights").glob("*.pt")):
        policy, _ = load_kept_policy(path)
        run = open_record(RESULTS, policy.run_config)
        if run is None or run.hash != policy.run_hash:
            print(f"{path.name}: no record of run {policy.run_hash}: skipped")
            continue
        run.record, run.kept_policy, run.weights_path = run.path, policy, path
        try:
            recorded = evaluate_runs([run], 20)[0]
        except RecordMissingError:
            recorded = None
        if recorded is not None:
            fresh = evaluate_policy(policy, run.make_env(), n_episodes=20, seed=0)
            if not np.array_equal(recorded.metrics["kappa"], fresh.metrics["kappa"]):
                print(f"{path.name}: the kept weights do not give the record's greedy test: not used")
                failed += 1
                continue
        readings = reading_evaluations([run])
        summary = ", ".join(f"{p}/{s} kappa {r[0].metrics['kappa'].mean():.3f}" for (p, s), r in readings.items())
        print(f"{path.name} ({run.hash}): {summary}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
