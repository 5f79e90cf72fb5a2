"""Train the study's runs at a budget, one shard of the plan per process, each run's record written
as it finishes (issue 18): the runs `etnapatrol reproduce --budget study` would train, without the
notebooks, so that a study spread over sessions and machines keeps every run it finished.

    python scripts/study_runs.py --budget study --only 02 03 04 05 --shard 0/2 --runs-dir ../study-runs3/runs &
    python scripts/study_runs.py --budget study --only 02 03 04 05 --shard 1/2 --runs-dir ../study-runs3/runs &
    python scripts/study_runs.py --budget study --only 02 03 04 05 --dry-run     # the shards' runs
    etnapatrol reproduce --budget study --only 02 --runs-dir ../study-runs3/runs  # the figures, when done

Shard ``K/N`` trains the plan's runs ``K, K + N, K + 2N, ...`` (the plan in study order, shared runs
once) that have no record yet, one at a time: two shards side by side keep two cores busy with no
run waiting for another. A killed shard resumes its run from the last checkpoint when the same
command runs again. Each finished run's record (config, CSVs, done.json, and its evaluations under
every protocol and start reading, from its best weights) goes to ``<results-dir>/records/runs/<hash>/``;
the weights stay in the runs folder for the notebooks' other results.

``--queue`` replaces the fixed split: the process works through the whole plan and skips the runs
another process is training (their folder's lock is held, ``etnapatrol.runs.store.is_locked``),
re-reading the records before each run, so that processes started at any time, as many as there
are cores, share what is left and none sits idle behind a long shard while another's is empty:

    python scripts/study_runs.py --only 02 03 04 05 --queue --until 12:25 --runs-dir ../study-runs3/runs &
    python scripts/study_runs.py --only 02 03 04 05 --queue --until 12:25 --runs-dir ../study-runs3/runs &

``--until HH:MM`` (UTC, the next such time) starts a run only if its estimated time left (the mean wall time of
the recorded runs of its cost class, ``etnapatrol.study.costs``, less what its checkpoint has
done, with a 10% margin) ends before then: a session that will end takes the shard's next run
that fits instead of one it would lose, and stops when none fits. With ``--fill`` it then trains
the run with the least time left anyway, until the session ends: on a machine that keeps the runs
folder the next session resumes it from its checkpoint (every 10 episodes), so runs longer than a
session finish over several; on a fresh machine the cores it used had nothing else to do.
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def parse_shard(text: str) -> tuple[int, int]:
    try:
        k, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard {text!r}: write K/N, e.g. 0/2") from None
    if not (n >= 1 and 0 <= k < n):
        raise argparse.ArgumentTypeError(f"--shard {text!r}: K/N needs N >= 1 and 0 <= K < N")
    return k, n


def shard_configs(budget: str, only, shard: tuple[int, int], results: Path, seeds=None, order: str = "seed") -> list:
    """The run configs of shard ``K/N`` of the plan that have no record under ``results`` yet.

    ``order="seed"`` (the default) takes the headline arms first (those the plan gives the most
    seeds: five, against the sweeps' three), and within each tier every arm's seed 0, then every
    arm's seed 1, and so on, so that each arm has two seeds, and each trend an interval, before any
    arm gets its third. A session can lose the run it is on, never the order of the rest.
    ``order="plan"`` keeps the plan's order (every seed of an arm before the next arm)."""
    from etnapatrol.study.reproduce import plan_configs
    from etnapatrol.study.run_records import open_record

    unique, arm_seeds = {}, {}
    for notebook, experiment, config in plan_configs(budget, only=only, seeds=seeds):
        unique.setdefault(config.run_hash(), (config, (notebook, experiment)))
        arm_seeds.setdefault((notebook, experiment), set()).add(config.seed)
    pairs = list(unique.values())
    if order == "seed":  # stable: the plan's order within a tier and seed
        pairs.sort(key=lambda pair: (-len(arm_seeds[pair[1]]), pair[0].seed))
    configs = [config for config, _ in pairs]
    k, n = shard  # shards of the whole plan, so that a run's shard never moves as others finish
    return [c for c in configs[k::n] if open_record(results, c) is None]


def queue_configs(budget: str, only, results: Path, runs_dir: Path, order: str = "seed") -> list:
    """The plan's runs with no record under ``results`` that no process is training now (their
    folder under ``runs_dir`` is not locked): what ``--queue`` takes its next run from."""
    from etnapatrol.runs.store import is_locked

    return [c for c in shard_configs(budget, only, (0, 1), results, order=order)
            if not is_locked(runs_dir / c.run_hash())]


def parse_until(text: str) -> dt.datetime:
    try:
        hour, minute = (int(x) for x in text.split(":"))
        now = dt.datetime.now(dt.timezone.utc)
        deadline = now.replace(hour=hour, minute=minute, second=0, microsecond=0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--until {text!r}: write HH:MM (UTC), e.g. 20:15") from None
    # the next such time: a session that starts at 22:30 and ends at 01:30 writes --until 01:15
    return deadline if deadline > now else deadline + dt.timedelta(days=1)


def seconds_left(config, runs_dir: Path, measured, loads=None) -> float | None:
    """The estimated wall time still to train ``config``: its cost class's recorded mean (a class
    with none: estimated by its step load, ``etnapatrol.study.costs``), times the share of its
    episodes its run folder has not done yet; None with nothing recorded to go by."""
    from etnapatrol.study.costs import estimate_seconds

    estimate = estimate_seconds(config, measured, loads)
    if estimate is None:
        return None
    from etnapatrol.runs.store import read_episodes

    done = len(read_episodes(runs_dir / config.run_hash())["episode"])  # 0 with no run folder yet
    return estimate[0] * max(0.0, 1.0 - done / config.budget.episodes)


def _measured(results: Path, budget: str):
    """(recorded wall times, step loads) of the budget's cost classes: what the estimates go by."""
    from etnapatrol.runs.budgets import get_budget
    from etnapatrol.study.costs import measured_loads, measured_times

    return measured_times(results, get_budget(budget)), measured_loads(results, get_budget(budget))


def fitting(configs: list, deadline: dt.datetime | None, runs_dir: Path, results: Path, budget: str):
    """The first config whose estimated time left ends before ``deadline`` (10% margin), or None."""
    if deadline is None:
        return configs[0] if configs else None
    measured, loads = _measured(results, budget)
    left = (deadline - dt.datetime.now(dt.timezone.utc)).total_seconds()
    for config in configs:
        seconds = seconds_left(config, runs_dir, measured, loads)
        if seconds is not None and 1.1 * seconds < left:
            return config
    return None


def filler(configs: list, runs_dir: Path, results: Path, budget: str):
    """``--fill``: of the runs that do not fit, the one with the least estimated time left (the
    furthest along, or the cheapest), to train until the session ends; None with nothing to go by."""
    measured, loads = _measured(results, budget)
    left = [(seconds_left(c, runs_dir, measured, loads), i) for i, c in enumerate(configs)]
    left = [(seconds, i) for seconds, i in left if seconds is not None]
    return configs[min(left)[1]] if left else None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", default="study")
    parser.add_argument("--only", nargs="+", default=None, help="notebooks (names or numbers); default: all")
    parser.add_argument("--shard", type=parse_shard, default=(0, 1), help="K/N: this process's share of the plan")
    parser.add_argument("--queue", action="store_true",
                        help="take the next run of the whole plan that no other process is training (instead of --shard)")
    parser.add_argument("--runs-dir", type=Path, default=ROOT / "runs")
    parser.add_argument("--results-dir", type=Path, default=ROOT / "results", help="where the records go")
    parser.add_argument("--order", choices=("seed", "plan"), default="seed",
                        help="seed: every arm's seed 0 first, then seed 1, ... (default); plan: the plan's order")
    parser.add_argument("--until", type=parse_until, default=None, metavar="HH:MM",
                        help="start only runs estimated to end before the next HH:MM UTC (the session's end)")
    parser.add_argument("--fill", action="store_true",
                        help="with --until: once no run fits, train the one with the least time left anyway, "
                             "until the session ends (it checkpoints, and resumes where the runs folder is kept)")
    parser.add_argument("--dry-run", action="store_true", help="list this shard's runs and stop")
    args = parser.parse_args(argv)

    from etnapatrol.runs.executors import TrainManyError, train_many
    from etnapatrol.runs.store import RunLockedError
    from etnapatrol.study.readings import reading_evaluations
    from etnapatrol.study.run_records import write_record

    if args.queue and args.shard != (0, 1):
        parser.error("--queue takes the whole plan: leave --shard out")
    if args.fill and args.until is None:
        parser.error("--fill fills the time after the last run that fits before --until HH:MM: give --until")
    if args.queue:
        configs = queue_configs(args.budget, args.only, args.results_dir, args.runs_dir, order=args.order)
    else:
        configs = shard_configs(args.budget, args.only, args.shard, args.results_dir, order=args.order)
    if args.dry_run:
        for c in configs:
            print(c.run_hash(), c.describe())
        what = "the queue" if args.queue else f"shard {args.shard[0]}/{args.shard[1]}"
        print(f"{what}: {len(configs)} runs without a record" + (" that no process is training" if args.queue else ""))
        return 0
    total, finished = len(configs), 0
    while True:
        if args.queue:  # what is left now: other processes record runs and hold others
            configs = queue_configs(args.budget, args.only, args.results_dir, args.runs_dir, order=args.order)
        if not configs:
            break
        config = fitting(configs, args.until, args.runs_dir, args.results_dir, args.budget)
        if config is None and args.fill:
            config = filler(configs, args.runs_dir, args.results_dir, args.budget)
            if config is not None:
                print(f"no run of the {len(configs)} left fits before {args.until:%H:%M} UTC: --fill trains "
                      f"{config.run_hash()} ({config.describe()}) until the session ends; it resumes from its "
                      f"checkpoint where {args.runs_dir} is kept", flush=True)
        if config is None:
            print(f"no run of the {len(configs)} left fits before {args.until:%H:%M} UTC: stopping", flush=True)
            break
        configs.remove(config)
        try:
            run, = train_many([config], args.runs_dir, workers=1, progress=False, keep_checkpoint=False)
        except TrainManyError as exc:
            if args.queue and all(isinstance(e, RunLockedError) for e in exc.failures.values()):
                continue  # another process took it between the look and the lock
            raise
        run.record = write_record(run, args.results_dir)
        reading_evaluations([run])  # every protocol and start reading, into the record
        finished += 1
        print(f"[{finished}/{total}] recorded {run.hash} ({config.describe()}): {run.record}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
