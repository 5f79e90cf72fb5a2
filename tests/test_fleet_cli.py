"""The fleet on the etnapatrol command (issue 20): bad input gets one line and exit status 2."""

from __future__ import annotations

import json

import pytest

from etnapatrol.cli import main
from etnapatrol.cli.fleet import fleet_run_folder, is_fleet_run


@pytest.mark.parametrize("argv, message", [
    (["baselines", "--drones", "two"], "--drones 'two': give whole numbers"),
    (["baselines", "--drones", "0", "--episodes", "1", "--max-steps", "5"], "--drones 0: a fleet needs at least one drone"),
    (["baselines", "--drones", "2", "--policies", "ring"], "--strategies ring: choose from"),
    (["baselines", "--drones", "2", "--set", "recovery_rate=0.1"], "--drones: the fleet table takes"),
    (["train", "--drones", "0"], "expected a number"),
    (["train", "--drones", "2", "--preset", "dqn"], "a fleet trains the fleet preset only"),
    (["export", "--policy", "tour", "--start", "14,7", "15,7", "-o", "x.plan"], "--start names 2 cells for one drone"),
    (["export", "--drones", "2", "--policy", "cyclic", "--start", "14,7", "-o", "x.plan"],
     "--start names 1 cell(s) for 2 drone(s)"),
    (["export", "--drones", "2", "--policy", "cyclic", "--start", "0,0", "14,7", "-o", "x.plan"], "start cell (0, 0) is not a flyable cell"),
    (["export", "--drones", "x", "--policy", "cyclic", "-o", "x.plan"], "--drones"),
])
def test_bad_fleet_input_is_one_line_and_exit_2(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_baselines_drones_prints_the_fleet_table(capsys):
    assert main(["baselines", "--drones", "2", "--policies", "cyclic", "--episodes", "2", "--max-steps", "20"]) == 0
    out = capsys.readouterr().out
    assert "cyclic        2" in out and "[" in out and "ideal share" in out


def test_a_fleet_run_folder_is_told_from_a_single_run(tmp_path):
    folder = fleet_run_folder(str(tmp_path), "etna", 3, "quick", 1)
    assert folder == tmp_path / "fleet" / "etna-n3-quick-s1"
    folder.mkdir(parents=True)
    assert not is_fleet_run(folder)
    (folder / "config.json").write_text(json.dumps({"map": "etna", "n_drones": 3}))
    assert is_fleet_run(folder)
