"""The classical fleet table in docs/fleet.md (issue 20, must show) is scripts/fleet_table.py's
output of its records, and the records are what the fleet evaluation measures."""

import importlib.util
from pathlib import Path

import pytest

from etnapatrol.fleet import fleet_table

ROOT = Path(__file__).resolve().parents[1]
SPEC = importlib.util.spec_from_file_location("fleet_table_script", ROOT / "scripts" / "fleet_table.py")
script = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(script)


def test_the_committed_block_is_the_records_table():
    assert script.committed_block() == script.block(script.load_records())
    assert script.main(["--check"]) == 0


def test_the_records_hold_every_strategy_and_fleet_size():
    for record in script.load_records():
        assert {(r["strategy"], r["n_drones"]) for r in record["rows"]} == {
            (s, n) for s in script.STRATEGIES for n in script.DRONES}
        assert (record["episodes"], record["moves"]) == (script.EPISODES, script.MOVES)


@pytest.mark.parametrize("map_name", ["etna", "alps"])
def test_a_recorded_row_is_measured_again(map_name):
    record = next(r for r in script.load_records() if r["map"] == map_name)
    recorded = next(r for r in record["rows"] if (r["strategy"], r["n_drones"]) == ("cyclic", 2))
    row = fleet_table(map_name, [2], ["cyclic"], n_episodes=script.EPISODES, seed=0, max_steps=script.MOVES)[0]
    for metric in ("kappa", "t_eff", "weighted_idleness", "worst_idleness"):
        assert row["summary"][metric] == pytest.approx(recorded["summary"][metric], rel=1e-12)


def test_the_ideal_line_divides_the_best_single_drone_by_n():
    record = script.load_records()[0]
    best = min(r["summary"]["weighted_idleness"]["mean"] for r in record["rows"] if r["n_drones"] == 1)
    line = next(ln for ln in script.table(record).splitlines() if ln.startswith("| *ideal: best single drone / 3*"))
    assert [c.strip() for c in line.split("|")][5] == f"{best / 3:.1f}"
