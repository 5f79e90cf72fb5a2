"""The learned fleet against the classical fleet strategies (issue 20, goal 4): train the shared
Double DQN (``--preset fleet``, ``etnapatrol train --drones N``) on Etna and the Alps for N = 2,
3 and 4 and seeds 0..4, test each run, and write the goal table.

    python scripts/fleet_study.py --train                          # every missing run, one at a time
    python scripts/fleet_study.py --train --maps etna --drones 2 --seeds 0
    python scripts/fleet_study.py --report                         # the table from what is recorded
    python scripts/fleet_study.py --why                            # where every fleet's moves go (why.json)
    python scripts/fleet_study.py --probe --maps etna --drones 2 4 --seeds 0   # the horizon probe

Each run trains in runs/fleet/<map>-n<N>-<budget>-s<seed>/ (the folder `etnapatrol train
--drones N` uses) and resumes from its checkpoint when the command is run again. When a run
finishes, its best weights fly the goal's test (interest relevance, 300 moves, 20 episodes from
seeds 0..19, the run's own same-cell rule: the preset's "illegal") and its record goes to results/records/fleet/<run>/
(config.json, episodes.csv, evaluations.csv, done.json with the training time, evaluation.json
with the test's summary and per-episode figures, and best.pt: the best weights alone, a few MB,
which ``DQNAgent.load`` reads, so that a clone without runs/ can fly the run again); a run with a
record is not trained again.

The goal (per map and N, over the five seeds, 95% percentile-bootstrap intervals over the seed
means, etnapatrol.measures.evaluation.seed_interval): kappa of at least 0.95, and a weighted
idleness below every classical fleet strategy's (results/fleet/table_<map>.json, which
scripts/fleet_table.py records). The table goes to results/fleet/README.md (generated: do not
edit by hand).

The horizon probe (``--probe``) tests the reading of why the learned fleet falls short: the
relevance law pays for a cell's recovery only for 1 / recovery_rate = 20 moves after a visit,
while N drones on one tour revisit a cell every n_cells / N moves (87 on Etna at N = 2). A probe
run is the goal's run with one parameter changed, recovery_rate = N / n_cells, so that the law
keeps paying up to the cyclic strategy's revisit period; it trains into
runs/fleet/<run>-horizon/ and is recorded in results/records/fleet-probes/, tested as the goal's
runs are, and reported beside the goal's run of the same seed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from etnapatrol.files import write_between

ROOT = Path(__file__).resolve().parents[1]
RECORDS = ROOT / "results" / "records" / "fleet"
OUT = ROOT / "results" / "fleet"
MAPS = ("etna", "alps")
DRONES = (2, 3, 4)
SEEDS = (0, 1, 2, 3, 4)
BUDGET = "quick"
TEST_EPISODES, TEST_MOVES = 20, 300
KAPPA_GOAL = 0.95
CLASSICAL = ("cyclic", "partition", "planner", "greedy")
RUN_FILES = ("config.json", "episodes.csv", "evaluations.csv")
PROBES = ROOT / "results" / "records" / "fleet-probes"
PROBE_SUFFIX = "-horizon"

from etnapatrol.study.fleet import FLEET_METRICS as METRICS  # noqa: E402
from etnapatrol.study.fleet import fleet_goal_verdict, learned_fleet  # noqa: E402
from etnapatrol.study.fleet import fleet_run_name as run_name  # noqa: E402


def _commit() -> str:
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()


def fly_test(folder: Path, weights: Path):
    """The goal's test (interest relevance, TEST_EPISODES x TEST_MOVES from seed 0, the run's own
    fleet settings) of the best weights in ``weights``, for the run recorded in ``folder``."""
    from etnapatrol.fleet import FleetEnv, SharedPolicy, evaluate_fleet
    from etnapatrol.learning.agent import DQNAgent

    config = json.loads((folder / "config.json").read_text())
    env_kwargs = {k: v for k, v in config["env"].items() if k not in ("starts", "max_steps", "relevance")}
    env = FleetEnv(config["map"], max_steps=TEST_MOVES, relevance="interest", **env_kwargs)
    agent = DQNAgent.load(weights, weights="best")
    return evaluate_fleet(SharedPolicy(agent), env, n_episodes=TEST_EPISODES, seed=0), env


def evaluate_run(folder: Path) -> dict:
    """The goal's test of a run's best weights: the summary and per-episode figures."""
    result, env = fly_test(folder, folder / "agent.pt")
    return {"weights": "best", "episodes": TEST_EPISODES, "moves": TEST_MOVES, "seed": 0, "same_cell": env.same_cell,
            "summary": result.summary(), "per_episode": {k: np.asarray(v).tolist() for k, v in result.metrics.items()},
            "drone_per_episode": {k: np.asarray(v).tolist() for k, v in result.drone_metrics.items()}}


WHY = OUT / "why.json"
WHY_STRATEGIES = ("cyclic", "partition", "planner", "greedy")


PROBE_POLICY = "learned, horizon probe"


def why(records: Path = RECORDS, maps=MAPS, drones=DRONES, probes_dir: Path = PROBES) -> dict:
    """Where each fleet's moves go on the goal's test (:func:`etnapatrol.fleet.metrics.revisit_shares`):
    every recorded run with its best weights (``best.pt``) and every classical strategy, at each
    (map, N) that has such a run. Episode means over the 20 test episodes; the learned rows one
    a seed."""
    from etnapatrol.fleet import fleet_table
    from etnapatrol.fleet.metrics import REVISIT_WINDOW, revisit_shares

    def row(name, seed, result):
        shares = revisit_shares(result.paths)
        return {"policy": name, "seed": seed,
                "weighted_idleness": float(np.mean(result.metrics["weighted_idleness"])),
                **{k: float(np.nanmean(v)) for k, v in shares.items()}}

    start = time.perf_counter()
    rows = []
    for map_name in maps:
        for n in drones:
            runs = [records / run_name(map_name, n, seed, BUDGET) for seed in SEEDS]
            runs = [r for r in runs if (r / "best.pt").is_file() and (r / "done.json").is_file()]
            if not runs:
                continue
            probes = [probes_dir / (run_name(map_name, n, seed, BUDGET) + PROBE_SUFFIX) for seed in SEEDS]
            for policy, folders in (("learned", runs), (PROBE_POLICY, [r for r in probes if (r / "done.json").is_file()])):
                for folder in folders:
                    result, _ = fly_test(folder, folder / "best.pt")
                    seed = json.loads((folder / "config.json").read_text())["seed"]
                    rows.append({"map": map_name, "n_drones": n, **row(policy, seed, result)})
            for r in fleet_table(map_name, drones=[n], strategies=WHY_STRATEGIES, n_episodes=TEST_EPISODES, seed=0,
                                 max_steps=TEST_MOVES, relevance="interest"):
                rows.append({"map": map_name, "n_drones": n, **row(r["strategy"], None, r["result"])})
    return {"commit": _commit(), "window": REVISIT_WINDOW, "episodes": TEST_EPISODES, "moves": TEST_MOVES,
            "wall_time_s": round(time.perf_counter() - start, 1), "rows": rows}


def why_section(path: Path = WHY) -> list[str]:
    """The report's section on where the moves go, from ``why.json`` (``--why``)."""
    if not path.is_file():
        return []
    data = json.loads(path.read_text())
    window = data["window"]
    lines = ["", "## Why the learned fleet falls short: where its moves go", "",
             f"Generated by `python scripts/fleet_study.py --why` (commit {data['commit']}): every learned run with its best weights and every classical "
             f"strategy on the goal's {data['episodes']} test episodes x {data['moves']} moves, the share of all the "
             "drones' moves that enter a cell no drone had visited (first), one the same drone visited at most "
             f"{window} moves before (self, within the relevance law's recovery horizon of {window} moves, "
             "where a visit pays less than a full recovery), one another drone did (other), or one last visited "
             "longer ago (late); median gap: moves since the cell's last visit, over the revisits. Learned: the "
             "mean over its seeds (their number in brackets).", "",
             "| map | N | policy | weighted idleness | first | self | other | late | median gap |",
             "|---|---|---|---|---|---|---|---|---|"]
    groups: dict[tuple, list[dict]] = {}
    for r in data["rows"]:
        groups.setdefault((r["map"], r["n_drones"], r["policy"]), []).append(r)
    keys = ("weighted_idleness", "first_visit", "self_revisit", "other_revisit", "late_revisit", "median_gap")
    means = {key: {k: float(np.mean([r[k] for r in rs])) for k in keys} for key, rs in groups.items()}
    for (map_name, n, policy), m in means.items():
        label = f"{policy} ({len(groups[(map_name, n, policy)])})" if policy.startswith("learned") else policy
        lines.append(f"| {map_name} | {n} | {label} | {m['weighted_idleness']:.1f} | {m['first_visit']:.3f} | "
                     f"{m['self_revisit']:.3f} | {m['other_revisit']:.3f} | {m['late_revisit']:.3f} | "
                     f"{m['median_gap']:.0f} |")
    learned = [(k, m) for k, m in means.items() if k[2] == "learned"]
    if learned:
        def span(values, fmt):
            low, high = min(values), max(values)
            return format(low, fmt) if format(low, fmt) == format(high, fmt) else f"{low:{fmt}} to {high:{fmt}}"

        routed = [m for k, m in means.items() if k[2] in ("cyclic", "partition")]
        lines += ["", f"Over the {len(learned)} (map, N) with learned runs, the learned fleet spends "
                      f"{span([m['self_revisit'] for _, m in learned], '.1%')} of its moves re-entering a cell its "
                      f"own drone left at most {window} moves before, and "
                      f"{span([m['other_revisit'] for _, m in learned], '.1%')} on one another drone did; cyclic "
                      f"and partition spend {span([m['self_revisit'] + m['other_revisit'] for m in routed], '.1%')} "
                      f"on both together. The learned fleet's median revisit gap is "
                      f"{span([m['median_gap'] for _, m in learned], '.0f')} moves, cyclic's and partition's "
                      f"{span([m['median_gap'] for m in routed], '.0f')}."]
    return lines


def keep_best_weights(folder: Path, target: Path) -> Path:
    """``target/best.pt``: the run's best weights alone (``DQNAgent.save(weights="best")``), atomically."""
    from etnapatrol.files import atomic_path
    from etnapatrol.learning.agent import DQNAgent

    with atomic_path(target / "best.pt") as tmp:
        DQNAgent.load(folder / "agent.pt").save(tmp, weights="best")
    return target / "best.pt"


def write_run_record(folder: Path, records: Path, external_s: float | None) -> Path:
    """Copy a finished run's small files, then its test, then done.json (last: the record is whole)."""
    target = records / folder.name
    target.mkdir(parents=True, exist_ok=True)
    for name in RUN_FILES:
        if (folder / name).is_file():
            shutil.copyfile(folder / name, target / name)
    (target / "evaluation.json").write_text(json.dumps(evaluate_run(folder), indent=1, default=float) + "\n")
    keep_best_weights(folder, target)
    rows = (folder / "episodes.csv").read_text().splitlines()
    config = {k: v for k, v in json.loads((folder / "config.json").read_text()).items() if k != "created"}
    done = {"episodes": int(rows[-1].split(",")[0]), "train_wall_time_s": float(rows[-1].split(",")[-1]),
            "command_wall_time_s": external_s, "commit": _commit(), "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "config_sha256": hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:12]}
    (target / "done.json").write_text(json.dumps(done, indent=1) + "\n")
    return target


def probe_env(map_name: str, n: int) -> dict:
    """The horizon probe's one change to the goal's run: recovery_rate = N / n_cells, so that the
    relevance law saturates at the cyclic strategy's revisit period (n_cells / N moves)."""
    from etnapatrol.fleet import FleetEnv

    return {"recovery_rate": n / FleetEnv(map_name, n_drones=n).dynamics.n_metric}


def train(maps, drones, seeds, runs_dir: Path, records: Path, budget: str = BUDGET, episodes: int | None = None,
          probe: bool = False) -> None:
    """Train (or resume) every run without a record, one at a time, recording each as it ends
    (``probe``: the horizon probe's runs, :func:`probe_env`)."""
    from etnapatrol.fleet.learning import train_fleet

    for map_name in maps:
        for n in drones:
            for seed in seeds:
                name = run_name(map_name, n, seed, budget) + (PROBE_SUFFIX if probe else "")
                if (records / name / "done.json").is_file():
                    continue
                folder = runs_dir / "fleet" / name
                start = time.perf_counter()
                print(f"training {name} into {folder}", flush=True)
                train_fleet(folder, map_name, n, budget=budget, seed=seed, episodes=episodes,
                            **(probe_env(map_name, n) if probe else {}))
                record = write_run_record(folder, records, round(time.perf_counter() - start, 1))
                done = json.loads((record / "done.json").read_text())
                kappa = json.loads((record / "evaluation.json").read_text())["summary"]["kappa"]["mean"]
                print(f"recorded {record.relative_to(ROOT) if record.is_relative_to(ROOT) else record}: "
                      f"{done['train_wall_time_s']:.0f} s of training, kappa {kappa:.3f}", flush=True)


def _classical(map_name: str) -> dict[int, dict[str, float]]:
    """N -> strategy -> mean weighted idleness, from scripts/fleet_table.py's record."""
    path = OUT / f"table_{map_name}.json"
    if not path.is_file():
        return {}
    out: dict[int, dict[str, float]] = {}
    for row in json.loads(path.read_text())["rows"]:
        if row["strategy"] in CLASSICAL:
            out.setdefault(row["n_drones"], {})[row["strategy"]] = row["summary"]["weighted_idleness"]["mean"]
    return out


def _verdict(n_seeds: int, kappa: np.ndarray, wi_high: float, best_name: str | None, best: float | None) -> str:
    return fleet_goal_verdict(n_seeds, float(np.mean(kappa)), wi_high, best_name, best, KAPPA_GOAL, len(SEEDS))


def report(records: Path = RECORDS, budget: str = BUDGET, why_path: Path | None = WHY) -> str:
    lines = ["# The learned fleet against the classical fleet strategies", "",
             "Generated by `python scripts/fleet_study.py --report` from results/records/fleet/; do not edit by hand.",
             f"One shared Double DQN for every drone (`--preset fleet`, budget `{budget}`), best weights; each run "
             f"tested on {TEST_EPISODES} episodes x {TEST_MOVES} moves (interest relevance, seeds 0..{TEST_EPISODES - 1},",
             "the preset's same-cell rule illegal; the classical strategies' under penalized, which never constrains",
             "them more). Mean over the training seeds [95% percentile-bootstrap interval over the",
             "seed means] (seed means in brackets after it). Goal: kappa >= 0.95, and a weighted idleness whose",
             "interval lies below the mean of every classical fleet strategy (cyclic, partition, planner, greedy;",
             "results/fleet/table_<map>.json, scripts/fleet_table.py) at the same N.", "",
             "| map | N | seeds | train s/run | kappa | T_eff | weighted idleness | best classical WI | verdict |",
             "|---|---|---|---|---|---|---|---|---|"]
    learned = learned_fleet(records, MAPS, DRONES, SEEDS, budget)
    classical_by_map = {m: _classical(m) for m in MAPS}
    for map_name in MAPS:
        classical = classical_by_map[map_name]
        for n in DRONES:
            by_n = classical.get(n, {})
            best_name = min(by_n, key=by_n.get) if by_n else None
            best = by_n.get(best_name) if best_name else None
            best_cell = f"{best:.1f} ({best_name})" if best is not None else "not recorded"
            fleet = learned.get((map_name, n))
            if fleet is None:
                lines.append(f"| {map_name} | {n} | - | - | not trained | | | {best_cell} | "
                             f"pending (0 of {len(SEEDS)} seeds) |")
                continue
            cells = []
            for metric, digits in METRICS:
                means = fleet.seed_means[metric]
                low, high = fleet.interval(metric)
                interval = f" [{low:.{digits}f}, {high:.{digits}f}]" if len(means) > 1 else ""
                cells.append(f"{means.mean():.{digits}f}{interval} ({', '.join(f'{m:.{digits}f}' for m in means)})")
            verdict = _verdict(len(fleet.seeds), fleet.seed_means["kappa"], fleet.upper("weighted_idleness"),
                               best_name, best)
            lines.append(f"| {map_name} | {n} | {', '.join(map(str, fleet.seeds))} | "
                         f"{min(fleet.train_s):.0f}-{max(fleet.train_s):.0f} | "
                         + " | ".join(cells) + f" | {best_cell} | {verdict} |")
    probes = probe_rows(records, records.parent / PROBES.name, learned)
    lines += ["", greedy_line(learned, classical_by_map)]
    lines += ["", probe_line(probes)] if probes else []
    lines += ["", progress_line(learned)]
    lines += probe_table(probes)
    lines += why_section(why_path) if why_path is not None else []
    lines += earlier_section(records.parent / "fleet-earlier")
    text = "\n".join(lines) + "\n"
    return text


GREEDY_LINE = "Against the greedy fleet"


def greedy_line(learned: dict, classical: dict[str, dict[int, dict[str, float]]]) -> str:
    """Where the learned fleet stands against the greedy fleet (each drone its one-step greedy move,
    from scripts/fleet_table.py's record): its weighted-idleness interval over seeds below greedy's mean, above it, or around it,
    at each (map, N) with at least two seeds."""
    places: dict[str, list[str]] = {"below": [], "above": [], "around": []}
    for (map_name, n), fleet in sorted(learned.items(), key=lambda kv: (MAPS.index(kv[0][0]), kv[0][1])):
        greedy = classical.get(map_name, {}).get(n, {}).get("greedy")
        if greedy is None or len(fleet.seeds) < 2:
            continue
        low, high = fleet.interval("weighted_idleness")
        where = "below" if high < greedy else "above" if low > greedy else "around"
        places[where].append(f"{map_name} N = {n} ({fleet.seed_means['weighted_idleness'].mean():.1f} vs {greedy:.1f})")
    said = [f"{words} at {', '.join(places[key])}" for key, words in
            (("below", "lies below greedy's mean"), ("above", "lies above it"), ("around", "contains it"))
            if places[key]]
    if not said:
        return f"{GREEDY_LINE}: no (map, N) has two seeds yet."
    return (f"{GREEDY_LINE} (each drone its one-step greedy move), the learned fleet's weighted-idleness "
            f"interval {'; '.join(said)} (learned seed mean vs greedy's mean).")


def progress_line(learned: dict) -> str:
    """How many of the goal's runs are recorded, how many remain and what they cost at the recorded
    mean training time (the records' own times, so the line cannot go stale)."""
    total = len(MAPS) * len(DRONES) * len(SEEDS)
    times = [t for fleet in learned.values() for t in fleet.train_s]
    left = total - len(times)
    text = f"Recorded: {len(times)} of the goal's {total} runs; {left} remain"
    if times and left:
        mean = float(np.mean(times))
        text += (f", about {left * mean / 3600:.1f} h one at a time at the records' mean training time "
                 f"({mean / 60:.0f} min a run, each measured beside other work on the other core)")
    return text + "."


PROBE_LINE = "The horizon probe"


def probe_rows(records: Path, probes: Path, learned: dict | None = None) -> list[dict]:
    """The horizon probe's recorded runs (``--probe``), each with its test, the goal's run of the
    same map, N and seed, and where its weighted idleness lies against the goal's interval over
    seeds (``interval``: that interval, ``where``: inside, below or above it; both None with fewer
    than 2 goal seeds). ``learned``: the goal's :func:`learned_fleet`, read from ``records`` when
    not given."""
    folders = sorted(p.parent for p in probes.glob("*/done.json")) if probes.is_dir() else []
    if folders and learned is None:
        learned = learned_fleet(records, MAPS, DRONES, SEEDS, BUDGET)
    rows = []
    for folder in folders:
        config = json.loads((folder / "config.json").read_text())
        summary = json.loads((folder / "evaluation.json").read_text())["summary"]
        goal_run = records / folder.name.removesuffix(PROBE_SUFFIX) / "evaluation.json"
        fleet = learned.get((config["map"], config["n_drones"]))
        if fleet is not None and len(fleet.seeds) < 2:
            fleet = None
        wi = summary["weighted_idleness"]["mean"]
        low, high = fleet.interval("weighted_idleness") if fleet is not None else (None, None)
        rows.append({"config": config, "summary": summary,
                     "train_s": json.loads((folder / "done.json").read_text())["train_wall_time_s"],
                     "goal": json.loads(goal_run.read_text())["summary"] if goal_run.is_file() else None,
                     "fleet": fleet, "interval": None if fleet is None else (low, high),
                     "where": None if fleet is None else "below" if wi < low else "above" if wi > high else "inside"})
    return rows


def probe_line(rows: list[dict]) -> str:
    """One line on the horizon probe's runs (:func:`probe_rows`): how many lie inside, below and
    above the goal's interval."""
    places = [r["where"] for r in rows if r["where"] is not None]
    counts = {where: places.count(where) for where in ("inside", "below", "above")}
    return (f"{PROBE_LINE} (the goal's run with the relevance law paying up to cyclic's revisit period instead of "
            f"20 moves): of its {len(places)} runs placed against the goal runs' interval over seeds, "
            f"{counts['inside']} lie inside it, {counts['below']} below it (better) and {counts['above']} above it "
            f"(results/fleet/README.md).")


def probe_table(rows: list[dict]) -> list[str]:
    """The report's section on the horizon probe's runs (:func:`probe_rows`), each beside the goal's
    run of the same map, N and seed, on the goal's test."""
    if not rows:
        return []
    lines = ["", "## The horizon probe: the relevance law paying up to the cyclic revisit period", "",
             "Each probe run is the goal's run of the same map, N and seed with one change, recovery_rate = N / n_cells "
             "(`python scripts/fleet_study.py --probe`): the relevance law then pays for a cell's recovery up to "
             "n_cells / N moves after a visit, cyclic's revisit period, instead of 20. Same test as the goal "
             "table's (mean over the 20 episodes).", "",
             "| map | N | seed | recovery_rate (pays up to) | train s | kappa | T_eff | weighted idleness | "
             "the goal's run of that seed: kappa / T_eff / WI | the goal's WI over its seeds | probe's WI |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        config, fleet = r["config"], r["fleet"]
        rate = float(config["env"]["recovery_rate"])
        figures = " | ".join(f"{r['summary'][m]['mean']:.{d}f}" for m, d in METRICS)
        goal = " / ".join(f"{r['goal'][m]['mean']:.{d}f}" for m, d in METRICS) if r["goal"] else "not recorded"
        if fleet is None:
            spread = "fewer than 2 seeds"
        else:
            low, high = r["interval"]
            spread = f"{fleet.mean('weighted_idleness'):.1f} [{low:.1f}, {high:.1f}] ({len(fleet.seeds)} seeds)"
        where = "-" if r["where"] is None else f"{r['where']} the interval"
        lines.append(f"| {config['map']} | {config['n_drones']} | {config['seed']} | {rate:.4f} ({1 / rate:.0f} moves) | "
                     f"{r['train_s']:.0f} | {figures} | {goal} | {spread} | {where} |")
    return lines


def earlier_section(folder: Path) -> list[str]:
    """The runs of earlier presets (not in the goal), each test split into the episodes in which its
    drones met (shared a cell on some step) and those in which they never did."""
    runs = sorted(p for p in folder.glob("*/evaluation.json")) if folder.is_dir() else []
    if not runs:
        return []
    lines = ["", f"## Runs of earlier presets ({folder.relative_to(ROOT) if folder.is_relative_to(ROOT) else folder}/, "
                 "not in the goal)", "",
             "Each run's test (best weights) split by whether its drones ever shared a cell in the episode.", "",
             "| run | same-cell rule | kappa | weighted idleness | episodes the drones met | steps shared where they met "
             "| met: kappa / WI | apart: kappa / WI |",
             "|---|---|---|---|---|---|---|---|"]
    for path in runs:
        data = json.loads(path.read_text())
        shared = np.asarray(data["drone_per_episode"]["shared_steps"])[:, 0]
        kappa, wi = (np.asarray(data["per_episode"][m]) for m in ("kappa", "weighted_idleness"))
        met = shared > 0
        split = [f"{kappa[m].mean():.3f} / {wi[m].mean():.1f}" if m.any() else "-" for m in (met, ~met)]
        lines.append(f"| {path.parent.name} | {data['same_cell']} | {kappa.mean():.3f} | {wi.mean():.1f} | "
                     f"{int(met.sum())} of {len(met)} | {int(shared[met].min()) if met.any() else 0}-"
                     f"{int(shared[met].max()) if met.any() else 0} of {data['moves']} | {split[0]} | {split[1]} |")
    return lines


README_BEGIN = "<!-- fleet-learned: begin (scripts/fleet_study.py --report) -->"
README_END = "<!-- fleet-learned: end -->"


def readme_table(report_text: str) -> str:
    """The README's copy of the report's goal table (its header, separator and rows) and of its lines
    on the greedy fleet and the horizon probe."""
    lines = report_text.splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("|"))
    end = next((i for i in range(first, len(lines)) if not lines[i].startswith("|")), len(lines))
    said = [line for line in lines if line.startswith((GREEDY_LINE, PROBE_LINE + " ("))]
    return "\n".join(lines[first:end]) + "\n" + "".join(f"\n{line}\n" for line in said)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train", action="store_true", help="train and record every run that has no record")
    parser.add_argument("--report", action="store_true", help="write results/fleet/README.md from the records")
    parser.add_argument("--maps", nargs="+", default=list(MAPS), choices=MAPS)
    parser.add_argument("--drones", type=int, nargs="+", default=list(DRONES), choices=DRONES)
    parser.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS), choices=SEEDS)
    parser.add_argument("--why", action="store_true",
                        help="fly every recorded run and the classical strategies again and write results/fleet/why.json: "
                             "where their moves go (first visits, recent revisits by the same or another drone)")
    parser.add_argument("--probe", action="store_true",
                        help="train and record the horizon probe's runs (recovery_rate = N / n_cells) for --maps, "
                             "--drones and --seeds into results/records/fleet-probes/")
    parser.add_argument("--runs-dir", type=Path, default=ROOT / "runs")
    args = parser.parse_args(argv)
    if args.train:
        train(args.maps, args.drones, args.seeds, args.runs_dir, RECORDS)
    if args.probe:
        train(args.maps, args.drones, args.seeds, args.runs_dir, PROBES, probe=True)
    OUT.mkdir(parents=True, exist_ok=True)
    if args.why:
        WHY.write_text(json.dumps(why(), indent=1) + "\n")
    if args.report or args.why or not (args.train or args.probe):
        text = report()
        (OUT / "README.md").write_text(text)
        write_between(ROOT / "README.md", README_BEGIN, README_END, readme_table(text))
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
