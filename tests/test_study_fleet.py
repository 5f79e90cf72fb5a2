"""Notebook 07's fleet study (etnapatrol.study.fleet): the learned fleet read from its run records,
its numbers, table and verdict against the classical strategies, and the figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from etnapatrol import plotting, study
from etnapatrol.measures.evaluation import seed_interval

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "results" / "records" / "fleet"


def _fake_record(root: Path, name: str, wi: float, kappa: float, moves: int = 300, train_s: float = 100.0) -> None:
    folder = root / name
    folder.mkdir(parents=True)
    summary = {m: {"mean": v} for m, v in (("kappa", kappa), ("t_eff", 30.0), ("weighted_idleness", wi))}
    (folder / "evaluation.json").write_text(json.dumps({"moves": moves, "summary": summary}))
    (folder / "done.json").write_text(json.dumps({"train_wall_time_s": train_s}))


def _rows(n_values: dict[tuple[str, int], float]) -> list[dict]:
    """Fleet-table rows with only the summaries the study reads."""
    return [{"strategy": s, "n_drones": n,
             "summary": {m: {"mean": v if m == "weighted_idleness" else 0.9, "ci_low": v - 1, "ci_high": v + 1}
                         for m in ("kappa", "t_eff", "weighted_idleness")}}
            for (s, n), v in n_values.items()]


def test_the_committed_learned_fleet_record_is_read_as_written():
    name = study.fleet_run_name("etna", 2, 0)
    if not (COMMITTED / name / "done.json").is_file():
        pytest.skip("no committed fleet record of etna, N = 2, seed 0")
    written = json.loads((COMMITTED / name / "evaluation.json").read_text())["summary"]
    learned = study.learned_fleet(COMMITTED, ["etna"], [2], seeds=[0])
    fleet = learned["etna", 2]
    assert fleet.seeds == (0,)
    assert fleet.mean("weighted_idleness") == written["weighted_idleness"]["mean"]
    assert fleet.mean("kappa") == written["kappa"]["mean"]
    assert all(np.isnan(fleet.interval("kappa")))  # one seed: no interval over seeds
    # another episode length than the record's test: not drawn beside those strategies
    assert study.learned_fleet(COMMITTED, ["etna"], [2], seeds=[0], moves=30) == {}


def test_seed_means_interval_and_missing_or_partial_records(tmp_path):
    for seed, wi in ((0, 90.0), (1, 100.0), (3, 95.0)):
        _fake_record(tmp_path, study.fleet_run_name("alps", 3, seed), wi, 0.96)
    # a record without done.json is not whole: skipped
    (tmp_path / study.fleet_run_name("alps", 3, 4)).mkdir()
    (tmp_path / study.fleet_run_name("alps", 3, 4) / "evaluation.json").write_text("{}")
    learned = study.learned_fleet(tmp_path, ["alps", "etna"], [2, 3])
    assert list(learned) == [("alps", 3)]
    fleet = learned["alps", 3]
    assert fleet.seeds == (0, 1, 3)
    assert fleet.mean("weighted_idleness") == pytest.approx(95.0)
    assert fleet.interval("weighted_idleness") == seed_interval(np.array([90.0, 100.0, 95.0]))
    # the record's seeds are those found, never the list asked for
    assert study.fleet_seeds(learned) == {"learned fleet, alps, N = 3": [0, 1, 3]}
    assert study.fleet_seeds({}) == {"learned fleet (none recorded)": []}


def test_the_note_gives_the_verdict_against_the_best_classical_strategy(tmp_path):
    tables = {"etna": _rows({("cyclic", 1): 150.0, ("cyclic", 2): 80.0, ("planner", 2): 90.0,
                             ("cyclic", 3): 60.0})}
    for seed in range(5):
        _fake_record(tmp_path, study.fleet_run_name("etna", 2, seed), 70.0 + seed * 0.1, 0.97)
    _fake_record(tmp_path, study.fleet_run_name("etna", 3, 0), 66.0, 0.97)
    learned = study.learned_fleet(tmp_path, ["etna"], [2, 3])
    note = study.fleet_note(tables, learned)
    assert "etna, N = 2: the learned fleet (5 seeds)" in note and "below the best classical strategy's (cyclic, 80.0): goal met" in note
    assert "etna, N = 3: the learned fleet (1 seed) kappa 0.970, weighted idleness 66.0, 10% above" in note
    assert "pending (1 of 5 seeds)" in note
    # a fleet below the goal's kappa does not meet it, whatever its idleness
    low = {("etna", 2): study.LearnedFleet("etna", 2, tuple(range(5)), {"kappa": np.full(5, 0.9),
           "t_eff": np.full(5, 30.0), "weighted_idleness": np.full(5, 70.0)}, (1.0,) * 5)}
    assert "goal not met" in study.fleet_note(tables, low)
    numbers = study.fleet_numbers(tables, learned)
    assert numbers["etna, N = 2, cyclic: weighted_idleness"] == 80.0
    assert numbers["etna, N = 2, learned fleet (5 seeds): weighted_idleness"] == pytest.approx(70.2)


def test_the_table_gives_the_share_of_the_ideal(tmp_path):
    tables = {"etna": _rows({("cyclic", 1): 150.0, ("planner", 1): 120.0, ("cyclic", 2): 80.0})}
    _fake_record(tmp_path, study.fleet_run_name("etna", 2, 0), 75.0, 0.97)
    table = study.fleet_summary_table(tables, study.learned_fleet(tmp_path, ["etna"], [2]), 20, 300)
    rows = {(r[1], r[2]): r for r in table.rows}
    assert rows[2, "cyclic"][-1] == f"{120.0 / (2 * 80.0):.2f}"        # I(1) is the best single drone's
    assert rows[2, "learned fleet"][-1] == f"{120.0 / (2 * 75.0):.2f}"
    assert rows[2, "learned fleet"][3] == "1 seed" and rows[2, "learned fleet"][6] == "75.0"
    assert rows[2, "cyclic"][6] == "80.0 [79.0, 81.0]"


def test_the_figures_draw_strategies_learned_fleet_and_visits(tmp_path):
    tables = study.fleet_tables(["etna"], [1, 2], ["cyclic", "greedy"], n_episodes=2, max_steps=20)
    for seed in (0, 1):
        _fake_record(tmp_path, study.fleet_run_name("etna", 2, seed), 20.0 + seed, 0.9, moves=20)
    learned = study.learned_fleet(tmp_path, ["etna"], [1, 2], moves=20)
    fig = plotting.fleet_vs_size(tables, learned)
    ax = fig.axes[0]
    labels = [line.get_label() for line in ax.get_lines()]
    assert "cyclic" in labels and "greedy" in labels and any("ideal" in s for s in labels)
    assert any("learned fleet" in t.get_label() for t in ax.containers)
    n, largest, maps = study.largest_fleet(tables)
    assert n == 2 and set(largest["etna"]) == {"cyclic", "greedy"}
    visits = plotting.fleet_joint_visits(largest, maps)
    titles = [a.get_title() for a in visits.axes if a.get_title()]
    assert any(t.startswith("etna, cyclic:") and "cells never visited" in t for t in titles)
    path = plotting.save_figure(visits, tmp_path / "v.png")
    assert path.stat().st_size > 5000
