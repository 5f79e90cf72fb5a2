"""Choose the `study` budget by measurement (issue 18): train the tuned DDQN (text settings) at a
candidate schedule over five seeds, test every run under each protocol and start reading, and
compare the outcome with the thesis-budget runs' 95% interval over seeds.

    python scripts/study_budget.py --candidate S1 --seeds 0 1 2 3 4 --workers 2
    python scripts/study_budget.py --report            # the table from what is recorded

Every finished run's record (config, CSVs, done.json and its evaluations) goes to
results/records/runs/<hash>/ as it finishes, so a study spread over several sessions keeps what
it finished; a killed command resumes its runs from their checkpoints when run again. The table
goes to results/study_budget/README.md (generated: do not edit by hand).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
OUT = RESULTS / "study_budget"

from etnapatrol.measures.evaluation import seed_interval  # noqa: E402
from etnapatrol.runs.budgets import STUDY_CANDIDATES, Budget, get_budget  # noqa: E402
from etnapatrol.study.readings import PROTOCOL_READINGS, START_READINGS, reading_evaluations, tuned_run_config  # noqa: E402
from etnapatrol.study.run_records import open_record, write_record  # noqa: E402
from etnapatrol.study.trends import per_seed  # noqa: E402

METRICS = ("kappa", "t_eff", "weighted_idleness")
THESIS_SEEDS = (0, 1, 2, 3, 4)


def _runs_with_records(configs, runs_dir: Path):
    """Each config's finished Run (from runs/ when its weights are there, else its record)."""
    from etnapatrol.runs.store import Run

    out = []
    for config in configs:
        folder = runs_dir / config.run_hash()
        run = Run(folder, config) if (folder / "done.json").is_file() else open_record(RESULTS, config)
        if run is None:
            continue
        if run.path != folder or not (folder / "agent.pt").is_file():
            run.record = run.path  # a record without weights: it answers what it holds...
            kept = RESULTS / "weights" / f"tuned_etna-{config.budget.name}-seed{config.seed}-best.pt"
            if kept.is_file():  # ...and what its kept best weights can compute
                from etnapatrol.study import load_kept_policy

                policy, _ = load_kept_policy(kept)
                if policy.run_hash == run.hash:
                    run.kept_policy, run.weights_path = policy, kept
        else:
            run.record = write_record(run, RESULTS)
            if config.budget.name == "thesis":  # the anchor runs: weights kept, the candidates' not
                keep_best_weights(run)
        out.append(run)
    return out


def keep_best_weights(run) -> Path:
    """The run's best weights as a kept policy in results/weights/ (a few MB), so that a clone
    without runs/ can still test it under any protocol (`etnapatrol evaluate FILE`)."""
    from etnapatrol.study.context import save_kept_policy

    target = RESULTS / "weights" / f"tuned_etna-{run.config.budget.name}-seed{run.config.seed}-best.pt"
    return target if target.is_file() else save_kept_policy(run, target, "tuned_etna")


def train(candidate: str, seeds, workers: int, runs_dir: Path) -> None:
    from etnapatrol.runs.executors import train_many

    budget = STUDY_CANDIDATES[candidate]
    configs = [tuned_run_config("text", budget, s) for s in seeds]

    def record(run) -> None:  # each run as it finishes, while the others train on
        run.record = write_record(run, RESULTS)
        reading_evaluations([run])  # every protocol and start, into the record
        print(f"recorded {run.hash} ({budget}, seed {run.config.seed}): {run.record}", flush=True)

    train_many(configs, runs_dir, workers=workers, progress=False, keep_checkpoint=False, on_run=record)


def _summary(runs) -> dict:
    evaluations = reading_evaluations(runs) if runs else {}
    out = {"n_seeds": len(runs), "seeds": [r.config.seed for r in runs],
           "wall_time_s": [json.loads((Path(r.path) / "done.json").read_text()).get("wall_time") for r in runs]}
    for (protocol, start), results in evaluations.items():
        for metric in METRICS:
            values = per_seed(results, metric)
            low, high = seed_interval(values)
            out[f"{protocol}/{start}/{metric}"] = {"mean": float(values.mean()), "ci": [low, high],
                                                   "seed_means": [round(float(v), 4) for v in values]}
    return out


def report(runs_dir: Path) -> str:
    thesis = _summary(_runs_with_records([tuned_run_config("text", "thesis", s) for s in THESIS_SEEDS], runs_dir))
    rows = {"thesis budget": (get_budget("thesis"), thesis)}
    for name, budget in STUDY_CANDIDATES.items():
        runs = _runs_with_records([tuned_run_config("text", budget, s) for s in THESIS_SEEDS], runs_dir)
        if runs:
            rows[name] = (budget, _summary(runs))
    lines = ["# The `study` budget, chosen by measurement", "",
             "Generated by `python scripts/study_budget.py --report` from the run records; do not edit by hand.",
             "Tuned DDQN (Table 5.2, the thesis' text settings), Etna, rgb state, interest relevance; best",
             "weights; 20 test episodes per seed under each protocol (`thesis`: epsilon-greedy at the",
             "run's final training epsilon; `greedy`: the strict test) and start reading. Mean over seeds",
             "[95% percentile-bootstrap interval over the seed means]. A candidate matches when its mean",
             "lies inside the thesis-budget interval.", ""]
    for protocol in PROTOCOL_READINGS:
        for start in START_READINGS:
            lines += [f"## protocol `{protocol}`, start `{start}`", "",
                      "| budget | schedule | seeds | train s/run | " + " | ".join(METRICS) + " |",
                      "|---|---|---|---|" + "---|" * len(METRICS)]
            ref = thesis.get(f"{protocol}/{start}/kappa")
            for name, (budget, s) in rows.items():
                times = [t for t in s["wall_time_s"] if t]
                cells = []
                for metric in METRICS:
                    m = s.get(f"{protocol}/{start}/{metric}")
                    r = thesis.get(f"{protocol}/{start}/{metric}")
                    if m is None:
                        cells.append("not measured")
                        continue
                    inside = "" if name == "thesis budget" or r is None else (
                        " (inside)" if r["ci"][0] <= m["mean"] <= r["ci"][1] else " (outside)")
                    cells.append(f"{m['mean']:.3f} [{m['ci'][0]:.3f}, {m['ci'][1]:.3f}]{inside}")
                cost = f"{min(times):.0f}-{max(times):.0f}" if times else "-"
                lines.append(f"| {name} | {budget} | {s['seeds']} | {cost} | " + " | ".join(cells) + " |")
            if ref is None:
                lines.append("")
                lines.append("(no thesis-budget run recorded yet)")
            lines.append("")
    text = "\n".join(lines) + "\n"
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "README.md").write_text(text)
    return text


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--candidate", choices=sorted(STUDY_CANDIDATES), help="train this candidate schedule")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(THESIS_SEEDS))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--runs-dir", type=Path, default=ROOT / "runs")
    parser.add_argument("--report", action="store_true", help="write the comparison table")
    args = parser.parse_args(argv)
    if args.candidate:
        train(args.candidate, args.seeds, args.workers, args.runs_dir)
    if args.report or not args.candidate:
        print(report(args.runs_dir))
    return 0


if __name__ == "__main__":
    sys.exit(main())
