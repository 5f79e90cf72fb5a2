"""``etnapatrol reproduce``: regenerate every figure of the study from the notebooks.

    etnapatrol reproduce --budget smoke|quick|study|thesis [--only NAME ...] [--workers N] [--backend local|ray [--address A]]
                         [--results-dir DIR] [--runs-dir DIR] [--seeds 0,1] [--device cpu]

Runs ``notebooks/01_gridmap`` to ``06_beyond`` in order with papermill (kernel ``python3``),
keeps executed copies in ``<results-dir>/executed/`` and writes ``manifest.json`` and
``README.md`` in the results folder. Training runs are cached in the runs folder
(``<results-dir>/../runs`` by default), so an interrupted reproduce resumes where it stopped.
"""

from __future__ import annotations

import argparse
import sys

from . import UserError, int_at_least

__all__ = ["register"]


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds takes integers separated by commas (e.g. 0,1,2), got {text!r}")
    if not seeds or any(s < 0 for s in seeds):
        raise argparse.ArgumentTypeError(f"--seeds takes integers >= 0 separated by commas, got {text!r}")
    return seeds


_positive = int_at_least(1)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "reproduce", help="run the study notebooks and regenerate every figure into results/",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--budget", default="quick", choices=("smoke", "quick", "study", "thesis"),
                   help="training budget of every run (default: quick)")
    p.add_argument("--only", action="append", metavar="NAME",
                   help="run only this notebook (name, number or title part; repeat or comma-separate)")
    p.add_argument("--workers", type=_positive, default=1,
                   help="parallel training processes, or CPUs of the local Ray (default 1)")
    p.add_argument("--backend", default="local", choices=("local", "ray"),
                   help="where runs train: local processes, or one Ray task per run (default: local)")
    p.add_argument("--address", default=None,
                   help="with --backend ray: the Ray cluster to use ('auto' on a node of a cluster, or "
                        "HOST:PORT); default: a local Ray of --workers CPUs started for this command")
    p.add_argument("--from-records", action="store_true",
                   help="train nothing: every figure from the run records under <records>/records/runs/ "
                        "(a missing record is an error)")
    p.add_argument("--records", default=None, metavar="DIR",
                   help="with --from-records: the results folder holding records/runs/ (default: "
                        "--results-dir when it holds them, else the checkout's committed results/)")
    p.add_argument("--results-dir", default="results", help="where figures, tables and the manifest go")
    p.add_argument("--runs-dir", default=None, help="the run cache (default: <results-dir>/../runs)")
    p.add_argument("--notebooks-dir", default=None,
                   help="folder of the study notebooks (default: notebooks/ of the source checkout)")
    p.add_argument("--seeds", type=_seeds, default=None,
                   help="training seeds for every notebook (default: each notebook's own)")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda", "auto"), help="torch device")
    p.add_argument("--cell-timeout", type=_positive, default=None,
                   help="seconds a notebook cell may run (default: by budget)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="one bar for the whole plan: runs done of planned, the current run's episode, kappa "
                        "and steps/s (default: on in a terminal)")
    p.add_argument("--dry-run", action="store_true",
                   help="list the training runs it would make (cached or not) and stop")
    p.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    from etnapatrol.study.reproduce import default_runs_dir, format_plan, plan, reproduce

    if args.dry_run:
        runs_dir = args.runs_dir or default_runs_dir(args.results_dir)
        print(format_plan(plan(args.budget, only=args.only, seeds=args.seeds, runs_dir=runs_dir,
                               notebooks_dir=args.notebooks_dir, results_dir=args.results_dir)))
        return 0
    from etnapatrol.study.reproduce import NotebookFailedError

    try:
        manifest = reproduce(args.budget, only=args.only, workers=args.workers, backend=args.backend,
                             address=args.address, from_records=_records_source(args), results_dir=args.results_dir,
                             runs_dir=args.runs_dir, notebooks_dir=args.notebooks_dir, seeds=args.seeds,
                             device=args.device,
                             cell_timeout="budget" if args.cell_timeout is None else args.cell_timeout,
                             log=lambda msg: print(msg, file=sys.stderr), progress=args.progress)
    except NotebookFailedError as exc:  # the notebook's own traceback is in its executed copy
        print(f"etnapatrol reproduce: {exc}", file=sys.stderr)
        return 1
    made = len(manifest["figures"]) - len(manifest["missing"])
    print(f"{made} of {len(manifest['figures'])} figures and tables at {args.results_dir}/ "
          f"({manifest['total_wall_time_s'] / 60:.1f} min of notebooks); see {args.results_dir}/README.md")
    if manifest["missing"]:
        print(f"not made yet: {', '.join(manifest['missing'])}")
    return 0


def _records_source(args: argparse.Namespace):
    """``from_records`` for :func:`etnapatrol.study.reproduce.reproduce`: False, True (the records
    of --results-dir) or the folder holding them (--records, or the committed results/)."""
    from pathlib import Path

    from etnapatrol.study.reproduce import default_notebooks_dir

    if args.records is not None and not args.from_records:
        raise UserError("--records DIR names where --from-records reads the run records; add --from-records")
    if not args.from_records:
        return False
    if args.records is not None:
        return Path(args.records)
    if (Path(args.results_dir) / "records" / "runs").is_dir():
        return True
    committed = default_notebooks_dir().parent / "results"
    print(f"etnapatrol reproduce: {args.results_dir}/records/runs/ does not exist: reading the run records "
          f"of {committed}/", file=sys.stderr)
    return committed
