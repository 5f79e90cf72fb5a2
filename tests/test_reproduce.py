"""The reproduction runner: notebook selection, parameter checks, manifest and README (no kernel)."""

from __future__ import annotations

import json

import pytest

from etnapatrol import study
from etnapatrol.cli import build_parser, main
from etnapatrol.study import reproduce


def test_select_notebooks():
    assert reproduce.select_notebooks(None) == list(study.NOTEBOOKS)
    assert reproduce.select_notebooks(["03", "1"]) == ["01_gridmap", "03_dqn_vs_ddqn"]
    assert reproduce.select_notebooks(["alps_transfer,06_beyond.ipynb"]) == ["05_alps_transfer", "06_beyond"]
    with pytest.raises(reproduce.ReproduceError, match="did you mean 'dqn_vs_ddqn'"):
        reproduce.select_notebooks(["dqn_vs_dqn"])


def test_a_misspelled_parameter_is_an_error_naming_the_close_match():
    path = reproduce.default_notebooks_dir() / "02_state_representations.ipynb"
    declared = reproduce.check_parameters(path, {"budget": "smoke", "workers": 2})
    assert {"budget", "seeds", "results_dir", "runs_dir", "device", "workers"} <= set(declared)
    with pytest.raises(reproduce.ReproduceError, match="no parameter 'budgt': did you mean 'budget'"):
        reproduce.check_parameters(path, {"budgt": "smoke"})


def test_reproduce_checks_every_notebook_before_running_any(tmp_path):
    with pytest.raises(reproduce.ReproduceError, match="did you mean 'seeds'"):
        reproduce.reproduce("smoke", results_dir=tmp_path / "r", extra_parameters={"seedz": [0]}, log=None)
    assert not (tmp_path / "r" / "executed").exists()  # nothing ran
    with pytest.raises(reproduce.ReproduceError, match="unknown budget"):
        reproduce.reproduce("fast", results_dir=tmp_path / "r", log=None)


def test_notebook_parameters_leave_each_notebooks_seeds_alone(tmp_path):
    params = reproduce.notebook_parameters("06_beyond", budget="quick", results_dir=tmp_path, runs_dir=tmp_path,
                                           workers=2, device="cpu")
    assert "seeds" not in params and params["workers"] == 2
    assert reproduce.notebook_parameters("06_beyond", budget="quick", results_dir=tmp_path, runs_dir=tmp_path,
                                         workers=2, device="cpu", seeds=[3])["seeds"] == [3]


def test_manifest_and_readme_from_records(tmp_path):
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / study.FIGURES["5.18"].file).write_bytes(b"png")
    study.record_figure("5.18", tmp_path, ours={"DDQN: kappa (max)": 0.875}, budget="quick", seeds=[0])
    study.record_figure("5.14", tmp_path, ours={}, budget="quick", seeds=[0])  # recorded, file missing
    run = reproduce.NotebookRun("03_dqn_vs_ddqn", tmp_path / "executed" / "03.ipynb", 61.0, "ok")
    manifest = reproduce.write_manifest(tmp_path, budget="quick", notebook_runs=[run])
    assert set(study.THESIS_FIGURE_IDS) <= set(manifest["figures"])
    fig = manifest["figures"]["5.18"]
    assert fig["exists"] and fig["budget"] == "quick" and fig["thesis"]["DDQN: kappa (max)"] == 0.91
    assert fig["ours"] == {"DDQN: kappa (max)": 0.875}
    assert "5.18" not in manifest["missing"] and "5.14" in manifest["missing"] and "4.1" in manifest["missing"]
    assert manifest["notebooks"]["03_dqn_vs_ddqn"]["wall_time_s"] == 61.0
    assert json.loads((tmp_path / "manifest.json").read_text()) == manifest
    # a later run of another notebook keeps the first one's wall time
    again = reproduce.write_manifest(tmp_path, budget="quick",
                                     notebook_runs=[reproduce.NotebookRun("01_gridmap", tmp_path / "x", 5.0, "ok")])
    assert set(again["notebooks"]) == {"01_gridmap", "03_dqn_vs_ddqn"} and again["total_wall_time_s"] == 66.0
    readme = reproduce.write_readme(tmp_path, again).read_text()
    assert "![Fig. 5.18](figures/fig5_18_dqn_vs_ddqn_merit.png)" in readme
    assert "| DDQN: kappa (max) | 0.91 | 0.875 |" in readme
    assert "Budget **quick**" in readme and "*not made yet*" in readme
    assert "| [Fig. 5.18](#fig-518-figures-of-merit-comparison-for-dqn-and-ddqn-algorithms-with-300-moves-patrolling) " \
           "| DDQN: kappa (max) | 0.91 | 0.875 | quick |" in readme  # the headline table links the figure


def test_cli_registers_reproduce_and_reports_user_errors(capsys):
    parser = build_parser()
    args = parser.parse_args(["reproduce", "--budget", "smoke", "--only", "03", "--workers", "2"])
    assert (args.budget, args.only, args.workers) == ("smoke", ["03"], 2)
    assert main(["reproduce", "--budget", "smoke", "--only", "07_nothing"]) == 2
    assert "names no notebook" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parser.parse_args(["reproduce", "--budget", "medium"])
    with pytest.raises(SystemExit):
        parser.parse_args(["reproduce", "--seeds", "a,b"])
    assert main(["reproduce", "--budget", "smoke", "--notebooks-dir", "/nonexistent"]) == 2
    assert "--notebooks-dir" in capsys.readouterr().err


def test_dry_run_plan(tmp_path, capsys):
    rows = reproduce.plan("smoke", only=["03", "06"], runs_dir=tmp_path)
    assert [(r["experiment"], r["seed"]) for r in rows] == [
        ("dqn_interest", 0), ("ddqn_interest", 0),
        ("tuned_etna", 0), ("tuned_etna", 1), ("tuned_etna", 2),  # 06's own default seeds
        ("tuned_alps", 0), ("tuned_alps", 1), ("tuned_alps", 2),
        ("patrol_etna", 0), ("patrol_etna", 1), ("patrol_etna", 2),
        ("patrol_alps", 0), ("patrol_alps", 1), ("patrol_alps", 2),
        ("patrol_etna_reward_0", 0), ("patrol_etna_reward_1", 0), ("general", 0)]  # first seed only
    assert not any(r["cached"] for r in rows) and rows[0]["env_steps"] == 4 * 30
    assert reproduce.format_plan(rows).endswith("17 runs, 17 to train (2,040 environment steps; plus the SB3 runs of 06_beyond)")
    # at quick the patrol preset trains its own episodes, and the plan counts them
    quick = {r["experiment"]: r["env_steps"] for r in reproduce.plan("quick", only=["06"], runs_dir=tmp_path)}
    assert quick["patrol_alps"] == 160 * 300 and quick["tuned_alps"] in (0, 80 * 300)
    assert quick["general"] == 160 * 300  # the general preset keeps the patrol preset's episodes
    assert main(["reproduce", "--budget", "smoke", "--only", "05", "--dry-run", "--runs-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "tuned_alps" in out and "2 runs, 2 to train" in out


def test_the_commit_is_dirty_for_code_changes_not_for_results(tmp_path):
    import subprocess

    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "manifest.json").write_text("{}\n")
    (tmp_path / "code.py").write_text("x = 1\n")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    clean = reproduce._git_commit(tmp_path)
    assert clean is not None and not clean.endswith("-dirty")
    # what reproduce itself writes does not make the commit dirty...
    (tmp_path / "results" / "manifest.json").write_text('{"written": 1}\n')
    assert reproduce._git_commit(tmp_path) == clean
    # ...a change of the code does
    (tmp_path / "code.py").write_text("x = 2\n")
    assert reproduce._git_commit(tmp_path) == clean + "-dirty"


def test_a_manifest_rewritten_without_notebook_runs_keeps_the_commit_they_ran_at(tmp_path):
    (tmp_path / "manifest.json").write_text(json.dumps({"commit": "abc1234", "notebooks": {}}))
    manifest = reproduce.write_manifest(tmp_path)
    assert manifest["commit"] == "abc1234"
    assert json.loads((tmp_path / "manifest.json").read_text())["commit"] == "abc1234"


def test_from_records_reads_another_folders_records_and_writes_into_a_scratch_one(tmp_path, capsys):
    """`reproduce --from-records --records DIR --results-dir X`: the runs come from DIR's records
    (nothing trains, nothing is copied into X's records); without DIR, X's own records are looked
    for and their absence is the error that names the hashes."""
    from etnapatrol.study.run_records import RecordMissingError

    committed = tmp_path / "committed"
    trained = study.setup("03_dqn_vs_ddqn", budget="smoke", results_dir=committed,
                          runs_dir=tmp_path / "runs").train()
    hashes = sorted(r.hash for rs in trained.values() for r in rs)
    assert sorted(p.name for p in (committed / "records" / "runs").iterdir()) == hashes

    scratch, no_runs = tmp_path / "scratch", tmp_path / "no-runs"
    ctx = study.setup("03_dqn_vs_ddqn", budget="smoke", results_dir=scratch, runs_dir=no_runs,
                      from_records=str(committed))
    runs = ctx.train()
    assert sorted(r.hash for rs in runs.values() for r in rs) == hashes
    assert all(r.record.parent == committed / "records" / "runs" for rs in runs.values() for r in rs)
    assert not any(no_runs.iterdir()) and not any((scratch / "records").iterdir())
    with pytest.raises(RecordMissingError, match="have no record under"):
        study.setup("03_dqn_vs_ddqn", budget="smoke", results_dir=scratch, runs_dir=no_runs,
                    from_records=True).train()
    with pytest.raises(ValueError, match="does not exist; give a results folder holding records/runs/"):
        study.setup("03_dqn_vs_ddqn", budget="smoke", results_dir=scratch, from_records=str(tmp_path / "nope"))
    # the parameter reaches the notebook as the folder, a name its parameters cell declares
    params = reproduce.notebook_parameters("03_dqn_vs_ddqn", budget="smoke", results_dir=scratch, runs_dir=no_runs,
                                           workers=1, device="cpu", from_records=committed)
    assert params["from_records"] == str(committed)
    reproduce.check_parameters(reproduce.default_notebooks_dir() / "03_dqn_vs_ddqn.ipynb", params)
    # the command: --records without --from-records, and a folder without records, are one line each
    for argv, message in ((["--records", str(committed)], "add --from-records"),
                          (["--from-records", "--records", str(tmp_path / "nope")], "no records/runs/ there")):
        assert main(["reproduce", "--budget", "smoke", "--results-dir", str(scratch), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0]


def test_from_records_defaults_to_the_committed_records_for_a_scratch_results_dir(tmp_path, capsys):
    import argparse

    from etnapatrol.cli.reproduce import _records_source

    args = argparse.Namespace(from_records=True, records=None, results_dir=str(tmp_path / "scratch"))
    source = _records_source(args)
    assert source == reproduce.default_notebooks_dir().parent / "results"
    assert (source / "records" / "runs").is_dir() and "reading the run records of" in capsys.readouterr().err
    (tmp_path / "scratch" / "records" / "runs").mkdir(parents=True)
    assert _records_source(args) is True          # a results folder with its own records keeps them
    assert _records_source(argparse.Namespace(from_records=False, records=None, results_dir="x")) is False


def test_a_failing_notebook_is_one_line_and_exit_status_1(tmp_path, capsys):
    """A notebook that raises: the command says which and where its traceback is, in one line, and
    leaves the manifest with the notebook marked failed (no traceback from inside papermill)."""
    import nbformat

    nb = nbformat.v4.new_notebook(metadata={"kernelspec": {"name": "python3", "display_name": "Python 3",
                                                           "language": "python"}})
    nb.cells = [nbformat.v4.new_code_cell('budget = "smoke"\nresults_dir = "r"\nruns_dir = None\nworkers = 1\n'
                                          'device = "cpu"\nprogress = True', metadata={"tags": ["parameters"]}),
                nbformat.v4.new_code_cell('raise ValueError("the map folder has no grid.npy")')]
    (tmp_path / "nbs").mkdir()
    nbformat.write(nb, tmp_path / "nbs" / "01_gridmap.ipynb")
    code = main(["reproduce", "--budget", "smoke", "--only", "01", "--notebooks-dir", str(tmp_path / "nbs"),
                 "--results-dir", str(tmp_path / "results"), "--runs-dir", str(tmp_path / "runs"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 1
    assert "etnapatrol reproduce: notebook 01_gridmap failed: ValueError: the map folder has no grid.npy" in err
    assert "executed copy with the traceback" in err and "Traceback (most recent call last)" not in err
    manifest = json.loads((tmp_path / "results" / "manifest.json").read_text())
    assert manifest["notebooks"]["01_gridmap"]["status"] == "failed"
