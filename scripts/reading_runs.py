"""Train the tuned DDQN in the appendix' settings at the thesis budget (issue 18, the reading
decision): the runs that the reading table of results/thesis_vs_ours.md crosses with the text's.

    python scripts/reading_runs.py --seeds 0 1 2 --workers 2     # resumes from checkpoints
    python scripts/thesis_tables.py                              # the reading table again

Each finished run's record (config, CSVs, done.json and its evaluations under every protocol and
start reading) goes to results/records/runs/<hash>/ as it finishes, and its best weights to
results/weights/appendix_tuned_etna-thesis-seed<S>-best.pt (a few MB: a clone without runs/ can
test it again under any protocol). About 115 minutes a run on one core of this project's
machine, two side by side (the three text-settings runs: 6903-7053 s).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"

from etnapatrol.study.readings import reading_evaluations, tuned_run_config  # noqa: E402
from etnapatrol.study.run_records import write_record  # noqa: E402


def keep_best_weights(run) -> Path:
    from etnapatrol.study.context import save_kept_policy

    target = RESULTS / "weights" / f"appendix_tuned_etna-{run.config.budget.name}-seed{run.config.seed}-best.pt"
    return target if target.is_file() else save_kept_policy(run, target, "appendix_tuned_etna")


def main(argv=None) -> int:
    from etnapatrol.runs.executors import train_many

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--runs-dir", type=Path, default=ROOT / "runs")
    args = parser.parse_args(argv)
    configs = [tuned_run_config("appendix", "thesis", s) for s in args.seeds]

    def record(run) -> None:  # each run as it finishes, while the others train on
        run.record = write_record(run, RESULTS)
        reading_evaluations([run])
        kept = keep_best_weights(run)
        print(f"recorded {run.hash} (appendix settings, thesis budget, seed {run.config.seed}): {run.record}; "
              f"best weights: {kept}", flush=True)

    train_many(configs, args.runs_dir, workers=args.workers, progress=False, keep_checkpoint=False, on_run=record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
