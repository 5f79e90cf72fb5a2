"""What a notebook user sees (issue 12): captions that name the file on screen and its budget,
the plan's progress bar, and the ``map`` parameter of notebooks 01 and 05 (issue 10, item 7)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from etnapatrol import plotting, study
from etnapatrol.problem.maps import PatrolMap, load_map
from etnapatrol.runs.config import RunConfig
from etnapatrol.runs.executors import train_many
from etnapatrol.study import reproduce

REPO_MAPS = Path(__file__).resolve().parents[1] / "maps"


def _tiny_figure():
    return plotting.grid_map(PatrolMap.from_arrays(np.ones((2, 2)), name="tiny"))


# ------------------------------------------------------------------------------- captions


def test_the_caption_names_the_file_shown_and_its_budget(tmp_path):
    ctx = study.setup("01_gridmap", budget="smoke", results_dir=tmp_path / "results", runs_dir=tmp_path / "runs")
    shown = ctx.publish("4.1", _tiny_figure())
    html = shown._repr_html_()
    assert "<code>results/figures/fig4_1_gridmap.png</code>" in html
    assert "smoke (4 episodes x 30 moves, batch_size=16)" in html
    assert "`results/figures/fig4_1_gridmap.png`" in shown.markdown()


def test_a_smaller_budgets_caption_names_its_scratch_file_not_the_kept_one(tmp_path):
    quick = study.setup("01_gridmap", budget="quick", results_dir=tmp_path / "results", runs_dir=tmp_path / "runs")
    quick.publish("4.1", _tiny_figure())
    smoke = study.setup("01_gridmap", budget="smoke", results_dir=tmp_path / "results", runs_dir=tmp_path / "runs")
    html = smoke.publish("4.1", _tiny_figure())._repr_html_()
    header = html.split("</p>")[0]
    assert "<code>results/executed/scratch-smoke/figures/fig4_1_gridmap.png</code>" in header
    assert "<b>smoke (4 episodes x 30 moves" in header
    assert "results/figures/fig4_1_gridmap.png" not in header  # the committed file, named only in the note
    assert "Kept the quick-budget result in results/figures/fig4_1_gridmap.png" in html


def test_a_sweep_the_budget_overrides_says_so(tmp_path):
    ctx = study.setup("04_hyperparameters", budget="smoke", results_dir=tmp_path / "r", runs_dir=tmp_path / "runs")
    entry = ctx.publish("5.19", _tiny_figure()).entry
    assert "batch_size = 16" in entry["note"] and "same run" in entry["note"]
    assert ctx.publish("5.21", _tiny_figure()).entry["note"] is None  # learning rates are not overridden


# ------------------------------------------------------------------------------- progress


def test_one_bar_for_the_whole_plan(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("ETNAPATROL_PROGRESS", "1")
    configs = [RunConfig.create(map="etna", preset=p, obs="position", budget="smoke", agent={"network_size": 0.1})
               for p in ("dqn", "ddqn")]
    train_many(configs[:1], tmp_path, workers=1, progress=False)  # cached: counts as done
    train_many(configs, tmp_path, workers=1, progress=True)
    err = capsys.readouterr().err.replace("\r", "\n")
    last = [line for line in err.splitlines() if "runs done" in line][-1]
    assert last.startswith("2 of 2 runs done: 100%")
    assert f"run={configs[1].run_hash()}" in last and "episode=4/4" in last
    assert "kappa=" in last and "steps/s=" in last
    assert "1 of 2 runs done:  50%" in err  # it started with the cached run done


def test_reproduce_turns_the_kernels_bars_off():
    params = reproduce.notebook_parameters("03_dqn_vs_ddqn", budget="smoke", results_dir=Path("r"),
                                           runs_dir=Path("runs"), workers=1, device="cpu")
    assert params["progress"] is False


# ------------------------------------------------------------------------------- map parameter


@pytest.fixture()
def my_area(tmp_path):
    """A user's map folder: the Alps map under another name (made by the gridmap pipeline)."""
    folder = tmp_path / "my_area"
    shutil.copytree(REPO_MAPS / "alps", folder)
    return folder


def test_notebook_05_trains_the_transfer_on_the_users_map(tmp_path, my_area):
    ctx = study.setup("05_alps_transfer", budget="smoke", results_dir=tmp_path / "r", runs_dir=tmp_path / "runs",
                      map=str(my_area))
    configs = ctx.run_configs()
    assert configs["tuned_alps"][0].env["map"] == str(my_area)
    assert configs["tuned_etna"][0].env["map"] == "etna"
    assert ctx.map_name == "my_area" and ctx.output_dir == tmp_path / "r" / "executed" / "map-my_area"
    shown = ctx.publish("5.33", _tiny_figure())
    assert shown.image == tmp_path / "r" / "executed" / "map-my_area" / "figures" / "fig5_33_etna_vs_alps_merit.png"
    assert not (tmp_path / "r" / "figures" / "fig5_33_etna_vs_alps_merit.png").exists()
    assert "r/executed/map-my_area/figures/" in shown._repr_html_()


def test_the_thesis_map_is_the_study_as_committed(tmp_path):
    ctx = study.setup("05_alps_transfer", budget="smoke", results_dir=tmp_path / "r", runs_dir=tmp_path / "runs",
                      map="alps")
    assert ctx.map is None and ctx.output_dir == tmp_path / "r" and ctx.map_name == "Alps"


def test_a_map_parameter_where_the_experiment_needs_the_thesis_map_is_refused(tmp_path):
    with pytest.raises(ValueError, match="03_dqn_vs_ddqn has no map parameter.*01_gridmap, 05_alps_transfer"):
        study.setup("03_dqn_vs_ddqn", results_dir=tmp_path / "r", map="alps")


@pytest.mark.notebooks
def test_papermill_runs_01_on_a_users_map_folder(tmp_path, my_area):
    """`papermill -p map <folder>` (here through reproduce, which checks the parameter names)."""
    results = tmp_path / "results"
    manifest = reproduce.reproduce("smoke", only=["01"], results_dir=results, runs_dir=tmp_path / "runs",
                                   extra_parameters={"map": str(my_area)}, log=None, progress=False)
    assert manifest["notebooks"]["01_gridmap"]["status"] == "ok"
    mine = results / "executed" / "map-my_area"
    records = study.read_records(mine, "01_gridmap")
    # the Etna slot drew the user's map
    assert records["4.5"]["ours"]["flyable cells"] == load_map(my_area).n_flyable != load_map("etna").n_flyable
    assert (mine / "figures" / "fig4_1_gridmap.png").stat().st_size > 5000
    assert not (results / "figures" / "fig4_1_gridmap.png").exists()  # the study's own folder untouched


@pytest.mark.notebooks
def test_papermill_runs_05_on_a_users_map_folder(tmp_path, my_area):
    results = tmp_path / "results"
    manifest = reproduce.reproduce("smoke", only=["05"], results_dir=results, runs_dir=tmp_path / "runs",
                                   extra_parameters={"map": str(my_area)}, log=None, progress=False)
    assert manifest["notebooks"]["05_alps_transfer"]["status"] == "ok"
    records = study.read_records(results / "executed" / "map-my_area", "05_alps_transfer")
    assert "my_area: kappa (mean)" in records["5.33"]["ours"] and "my_area / Etna T_eff" in records["5.33"]["ours"]
    assert not (results / "records" / "05_alps_transfer.json").exists()
