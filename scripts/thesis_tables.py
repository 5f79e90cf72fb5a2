"""Write results/thesis_vs_ours.md from the committed run records (issue 18): every chapter-5
number of the thesis beside ours under its own test protocol and under the strict greedy one,
every thesis trend as a test over seeds, the reading that comes closest, and where the study
stands (runs recorded at each budget against the plan, and what they cost).

    python scripts/thesis_tables.py             # rewrites results/thesis_vs_ours.md

Nothing in the file is typed by hand: every number, seed list, count and time comes from the
records under results/records/runs/ (tests/test_thesis_tables.py checks that the committed file
is what this script writes).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
OUT = RESULTS / "thesis_vs_ours.md"

from etnapatrol.study import experiments as ex  # noqa: E402
from etnapatrol.study.readings import CHOSEN_READING, PROTOCOL_READINGS, START_READINGS, closest_reading, reading_rows  # noqa: E402
from etnapatrol.study.trends import (  # noqa: E402
    best_recorded,
    classical_references,
    format_thesis_table,
    thesis_table,
    trend_rows,
)

SEEDS = (0, 1, 2, 3, 4)
#: The table's start reading under each protocol: the chosen reading's under the thesis' test,
#: random cells under the strict greedy one.
TABLE_STARTS = {"thesis": CHOSEN_READING["start"], "greedy": "random"}


def _num(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{x:.3g}"


def _with_interval(mean: float, low: float, high: float) -> str:
    """``mean [low, high]``, or the mean alone where there is no interval (one seed)."""
    return f"{_num(mean)} [{_num(low)}, {_num(high)}]" if np.isfinite(low) and np.isfinite(high) else _num(mean)


def trends_section(results: Path) -> list[str]:
    lines = ["## The thesis' trends, as tests over seeds", "",
             "Difference of seed means (first arm minus second) with its 95% percentile-bootstrap interval "
             "(each arm's seeds resampled on their own), at the largest budget where both arms have three seeds or more (else the most).",
             ""]
    for protocol in ("thesis", "greedy"):
        lines += [f"### protocol `{protocol}`", "", "| trend | figure | metric | budget | seeds | difference [95%] | verdict |",
                  "|---|---|---|---|---|---|---|"]
        lines += _trend_rows(results, protocol)
        lines.append("")
    return lines


def _trend_rows(results: Path, protocol: str) -> list[str]:
    from etnapatrol.study.trends import TRENDS

    out = []
    for t in TRENDS:
        row = None
        used, evals = best_recorded(results, [t.first, t.second], SEEDS, protocol=protocol)
        if used is not None:
            (row,) = trend_rows(evals, [t])
        if row is None:
            out.append(f"| {t.name} | {t.figure} | {t.metric} | - | - | - | not measured |")
        else:
            seeds = "/".join(str(n) for n in row["n_seeds"])
            out.append(f"| {t.name} | {t.figure} | {t.metric} | {used} | {seeds} | "
                       f"{_with_interval(row['difference'], row['ci_low'], row['ci_high'])} | {row['verdict']} |")
    return out


def reading_section(results: Path) -> list[str]:
    lines = ["## Which reading reproduces: settings x protocol x start (thesis budget)", "",
             "The tuned DDQN at the thesis budget (1500 episodes x 300 moves), best weights, 20 tests a seed; "
             "distance: the mean relative gap to the thesis' numbers of that agent (Figs. 5.29, 5.33, the "
             "conclusion). Smaller is closer.", "",
             "| settings | protocol | start | seeds | distance | " + " | ".join(
                 c["quantity"] for c in _claim_names()) + " |",
             "|---|---|---|---|---|" + "---|" * len(_claim_names())]
    rows, missing = reading_table(results)
    for r in rows:
        cells = [_with_interval(c["mean"], c["ci_low"], c["ci_high"]) for c in r["claims"]]
        lines.append(f"| {r['setting']} | {r['protocol']} | {r['start']} | {r['n_seeds']} | {r['distance']:.3f} | "
                     + " | ".join(cells) + " |")
    lines.append("")
    if rows:
        best = closest_reading(rows)
        lines.append(f"Closest so far: **{best['setting']} settings, `{best['protocol']}` protocol, "
                     f"`{best['start']}` starts** (distance {best['distance']:.3f}, {best['n_seeds']} seeds). "
                     "`etnapatrol.study.CHOSEN_READING` names it "
                     f"({CHOSEN_READING['setting']} settings, `{CHOSEN_READING['protocol']}` protocol, "
                     f"`{CHOSEN_READING['start']}` starts; a test checks that it is the closest measured). "
                     "The study's thesis figures test its runs, which train in the text's settings, "
                     f"under its `{CHOSEN_READING['protocol']}` protocol from `{CHOSEN_READING['start']}` "
                     "starts, with the greedy test beside it as the strict one.")
    if missing:
        lines.append(f"Not measured yet (no recorded thesis-budget run with that evaluation): {', '.join(missing)}.")
    lines.append("")
    return lines


def reading_table(results: Path) -> tuple[list[dict], list[str]]:
    """The reading rows measured on the recorded thesis-budget runs, and the readings not measured."""
    from etnapatrol.study.readings import SETTINGS, tuned_run_config

    evaluations = {}
    for setting in SETTINGS:
        by = {}
        for p in PROTOCOL_READINGS:
            for s in START_READINGS:
                results_ = []
                for seed in SEEDS:
                    config = tuned_run_config(setting, "thesis", seed)
                    results_.extend(_recorded(results, config, p, s))
                by[(p, s)] = results_
        evaluations[setting] = by
    rows = [r for r in reading_rows(evaluations) if r["n_seeds"]]
    missing = [f"{setting} / {p} / {s}" for setting, by in evaluations.items() for (p, s), v in by.items() if not v]
    return rows, missing


def _claim_names():
    from etnapatrol.study.readings import READING_CLAIMS

    return [{"quantity": c.quantity} for c in READING_CLAIMS]


def _recorded(results: Path, config, protocol: str, start: str):
    from etnapatrol.study.analysis import evaluate_runs
    from etnapatrol.study.run_records import RecordMissingError, open_record

    run = open_record(results, config)
    if run is None:
        return []
    run.record = run.path
    try:
        return evaluate_runs([run], 20, protocol=protocol, start=start)
    except RecordMissingError:
        return []


def classical_section(refs) -> list[str]:
    """Every classical policy on the two maps under the agents' test: the bar a learned agent
    must clear, which the thesis' figures do not show (``refs``: :func:`classical_references`
    of every classical policy)."""
    from etnapatrol.classical import BASELINES
    from etnapatrol.measures.evaluation import seed_interval
    from etnapatrol.study.trends import per_seed

    names = list(BASELINES)
    metrics = ("kappa", "t_eff", "weighted_idleness")
    lines = ["## The classical bar", "",
             "Each classical policy on the thesis' maps (interest relevance, 300 moves), under the agents' test: "
             "5 groups of 20 episodes from seeded random starts (evaluation seeds 0-4), mean [95% bootstrap "
             "interval over the groups]. `greedy` is greedy on the thesis' reward law. A learned agent that "
             "does not beat the random walk has learned no patrol; one below greedy has learned less than "
             "a one-step lookahead.", "",
             "| map | policy | " + " | ".join(metrics) + " |", "|---|---|" + "---|" * len(metrics)]
    for experiment, label in (("tuned_etna", "Etna"), ("tuned_alps", "Alps")):
        for name in names:
            cells = []
            for metric in metrics:
                values = per_seed(refs[name][experiment], metric)
                low, high = seed_interval(values)
                cells.append(f"{_num(values.mean())} [{_num(low)}, {_num(high)}]")
            lines.append(f"| {label} | {name} | " + " | ".join(cells) + " |")
    lines.append("")
    return lines


def progress_section(results: Path) -> list[str]:
    from etnapatrol.study.run_records import list_records
    from etnapatrol.study.reproduce import plan

    records = list_records(results)
    lines = ["## Where the study stands", "",
             "Runs recorded under `results/records/runs/`, by budget, and the wall time each took (from its "
             "`done.json`; two runs side by side on this project's 2-core machine unless noted).", "",
             "| budget | recorded runs | presets | seeds | wall time a run (min-max) |", "|---|---|---|---|---|"]
    from etnapatrol.runs.budgets import BUDGETS, STUDY_CANDIDATES

    schedules = [("thesis", BUDGETS["thesis"].episodes, "thesis")]
    schedules += [(f"study {name}" + (" (chosen)" if b == BUDGETS["study"] else ""), b.episodes, "study")
                  for name, b in STUDY_CANDIDATES.items()]
    schedules += [("quick", BUDGETS["quick"].episodes, "quick")]
    chosen_times = []
    for label, episodes, budget in schedules:
        rows = [r for r in records if r["budget"] == budget and r["episodes"] == episodes]
        if not rows:
            continue
        times = [_wall_time(results, r["hash"]) for r in rows]
        times = [t for t in times if t]
        if budget == "study" and episodes == BUDGETS["study"].episodes:
            chosen_times = times
        seeds = sorted({r["seed"] for r in rows})
        span = f"{min(times) / 60:.1f}-{max(times) / 60:.1f} min" if times else "-"
        presets = sorted({r["preset"] for r in rows})
        counts = ", ".join(f"{p} x{sum(r['preset'] == p for r in rows)}" for p in presets)
        lines.append(f"| {label} ({episodes} episodes) | {len(rows)} | {counts} | {seeds} | {span} |")
    names = [n for n in ex.NOTEBOOK_EXPERIMENTS if n not in ("01_gridmap", "06_beyond")]
    rows = plan("study", only=names, results_dir=results, runs_dir=ROOT / "runs")
    todo = {r["hash"] for r in rows if not r["recorded"]}
    unique = {r["hash"] for r in rows}
    lines += ["", f"`etnapatrol reproduce --budget study` (notebooks 02-05) plans {len(unique)} runs at "
              f"{BUDGETS['study']}; {len(unique) - len(todo)} are recorded, {len(todo)} remain."]
    if chosen_times and todo:
        lines.append(_remaining_cost(results, todo, names))
    lines.append("")
    return lines


def _remaining_cost(results: Path, todo: set, names: list[str]) -> str:
    """The remaining runs' cost, each at the measured mean wall time of the recorded study runs of
    its cost class (observation, batch, network size), else estimated by its step load from the
    recorded classes (``etnapatrol.study.costs``)."""
    from etnapatrol.runs.budgets import BUDGETS
    from etnapatrol.study.costs import cost_class, estimate_seconds, measured_loads, measured_times
    from etnapatrol.study.reproduce import plan_configs

    measured = measured_times(results, BUDGETS["study"])
    loads = measured_loads(results, BUDGETS["study"])
    remaining = {config.run_hash(): config for _, _, config in plan_configs("study", only=names)
                 if config.run_hash() in todo}
    estimates = [estimate_seconds(config, measured, loads) for config in remaining.values()]
    total = sum(seconds for seconds, _ in estimates)
    like = sum(like_for_like for _, like_for_like in estimates)
    unmeasured = sorted({cost_class(config) for config in remaining.values()} - set(measured))
    classes = "; ".join(f"{key}: {np.mean(times) / 60:.0f} min (mean of {len(times)})"
                        for key, times in sorted(measured.items()))
    return (f"Measured a run at study, by what a gradient step costs: {classes}. At those times "
            f"({like} of the remaining {len(remaining)} runs have a recorded run of their class; the other "
            f"{len(remaining) - like} ({', '.join(unmeasured)}) are estimated by what a gradient step "
            "costs, the batch times the network's parameters, from the recorded classes of its observation), the remaining "
            f"runs take about {total / 3600:.0f} core-hours: {total / 3600 / 2:.0f} hours with two side by side on "
            "this machine's 2 cores.")


def _wall_time(results: Path, run_hash: str) -> float | None:
    return json.loads((results / "records" / "runs" / run_hash / "done.json").read_text()).get("wall_time")


def render(results: Path = RESULTS) -> str:
    """The text of results/thesis_vs_ours.md, from the records under ``results``."""
    from etnapatrol.classical import BASELINES
    from etnapatrol.study.trends import REFERENCE_POLICIES

    refs = classical_references(names=tuple(BASELINES))  # every classical policy on each claim's env, once
    lines = ["# The thesis' chapter-5 numbers beside ours", "",
             "Generated by `python scripts/thesis_tables.py` from the run records; do not edit by hand.", "",
             "Ours: the mean over training seeds [95% percentile-bootstrap interval over the seed means], from "
             "20 test episodes a seed, best weights, at the largest budget (study, thesis, quick) with at least "
             "three seeds recorded, else the one with the most, under the thesis' own test protocol (epsilon-greedy at the run's final training epsilon) "
             "from the chosen reading's starts, and under the strict greedy test from random starts. Verdict: reproduced when the thesis' value lies in our interval (for a "
             "bound, our interval lies under it); else ours lower / higher.", "",
             "The last column is the random walk and the greedy policy under the greedy column's test (random "
             "starts) and read the same way (5 groups of 20 episodes standing for 5 seeds; the classical bar below).", "",
             format_thesis_table(thesis_table(results, SEEDS, start=TABLE_STARTS),
                                 {name: refs[name] for name in REFERENCE_POLICIES}, start=TABLE_STARTS)]
    lines += classical_section(refs)
    lines += trends_section(results)
    lines += reading_section(results)
    lines += progress_section(results)
    return "\n".join(lines).rstrip() + "\n"


README = ROOT / "README.md"
README_START = "<!-- thesis-table:start: generated by scripts/thesis_tables.py from the run records -->"
README_END = "<!-- thesis-table:end -->"


def readme_block(text: str) -> str:
    """The README's copy of the thesis-vs-ours table: the first table of ``text`` (the rendered
    results/thesis_vs_ours.md) with the paragraph that says how to read it."""
    body = text.split("\n\n")
    intro = next(p for p in body if p.startswith("Ours: "))
    table = next(p for p in body if p.startswith("| figure | quantity |"))
    plan = next(p for p in body if p.startswith("`etnapatrol reproduce --budget study`"))
    return f"{intro}\n\n{table.rstrip()}\n\n**What the study costs, and what remains.** {plan.strip()}\n\n" \
           "The classical bar, the trends as tests, the reading decision and the runs recorded by budget: " \
           "[results/thesis_vs_ours.md](results/thesis_vs_ours.md).\n"


def with_readme_block(readme: str, text: str) -> str:
    """``readme`` with the block between its thesis-table markers replaced by :func:`readme_block`."""
    from etnapatrol.files import replace_between

    return replace_between(readme, README_START, README_END, readme_block(text), where="README.md")


if __name__ == "__main__":
    text = render()
    OUT.write_text(text)
    readme = README.read_text(encoding="utf-8")
    if README_START in readme:
        README.write_text(with_readme_block(readme, text), encoding="utf-8")
    sys.stdout.write(text)
