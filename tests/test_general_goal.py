"""scripts/general_goal.py (issue 21, item 6): the unseen map is what its committed image grids
to, and the runs the script evaluates are the runs its train commands make. No training."""

import importlib.util
import os
from pathlib import Path

import numpy as np

from etnapatrol.cli import build_parser, main
from etnapatrol.problem.maps import load_map

ROOT = Path(__file__).resolve().parents[1]
SPEC = importlib.util.spec_from_file_location("general_goal", ROOT / "scripts" / "general_goal.py")
general_goal = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(general_goal)


def test_the_committed_unseen_map_is_its_image_gridded(tmp_path, capsys):
    committed = load_map(ROOT / general_goal.UNSEEN)
    assert main(["gridmap", *general_goal.gridmap_args(ROOT / general_goal.UNSEEN / "source.png", tmp_path / "m")]) == 0
    again = load_map(tmp_path / "m")
    np.testing.assert_array_equal(again.grid, committed.grid)
    np.testing.assert_array_equal(again.interest, committed.interest)
    assert committed.shape == (17, 20) and int(committed.grid.sum()) == 165
    assert set(np.unique(committed.interest[committed.grid.astype(bool)])) == {64, 128, 191, 255}


def test_the_evaluated_runs_are_the_trained_runs(monkeypatch):
    from etnapatrol.cli.train import _build_run_config

    monkeypatch.chdir(ROOT)  # the script's paths are relative to the repository root
    for which in ("general", "per-map"):
        args = build_parser().parse_args(general_goal.train_args(which, 3))
        config = _build_run_config(args)
        assert Path("runs") / config.run_hash() == general_goal._run_folder(which, 3)
        assert config.preset == ("general" if which == "general" else "patrol") and config.seed == 3


def test_train_and_evaluate_at_smoke_write_what_the_goal_table_reads(tmp_path, monkeypatch):
    """The whole pipeline at smoke, in a scratch copy of the layout (runs/ and the unseen map)."""
    import json
    import shutil

    shutil.copytree(ROOT / general_goal.UNSEEN, tmp_path / general_goal.UNSEEN)
    monkeypatch.setattr(general_goal, "ROOT", tmp_path)
    for which in ("general", "per-map"):
        assert general_goal.main(["train", which, "--seed", "0", "--budget", "smoke"]) == 0
    out = tmp_path / "records"
    assert general_goal.main(["evaluate", "--budget", "smoke", "--episodes", "2", "--out", str(out)]) == 0
    general = json.loads((out / "general_seed0.json").read_text())
    per_map = json.loads((out / "per_map_seed0.json").read_text())
    assert general["map"] == per_map["map"] == "unseen" and general["n_episodes"] == 2
    classical = json.loads((out / "baselines_unseen.json").read_text())
    assert {"tour", "planner-revisit"} <= set(classical)
    recorded = sorted(p.name for p in (out / "records" / "runs").iterdir())
    assert recorded == sorted([general["run"], per_map["run"]])
    assert all((out / "records" / "runs" / h / "done.json").is_file() for h in recorded)
    # each run's best weights kept beside its record: evaluate flies the kept file as the run folder
    for which, figures in (("general", general), ("per_map", per_map)):
        kept = out / "weights" / f"{which.replace('_', '-')}-smoke-seed0-best.pt"
        again = tmp_path / f"{which}-kept.json"
        on_map = ["--map", str(tmp_path / general_goal.UNSEEN)] if which == "general" else []
        assert main(["evaluate", str(kept), *on_map, "--masked", "--episodes", "2", "--json", str(again)]) == 0
        assert json.loads(again.read_text())["episodes"] == figures["episodes"]
