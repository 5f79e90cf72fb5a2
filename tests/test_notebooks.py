"""The study notebooks: hygiene (as committed), then every notebook executed at the ``smoke``
budget under papermill (through ``etnapatrol reproduce``) with its declared figures checked, and
nbval (``--nbval-lax``) over smoke-parameterised copies.

The executions share one run cache, so each training run is trained once for the whole file.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

from etnapatrol import study
from etnapatrol.study import reproduce

NOTEBOOKS_DIR = reproduce.default_notebooks_dir()
REQUIRED_PARAMETERS = {"budget", "seeds", "results_dir", "runs_dir", "device", "workers", "backend", "address",
                       "progress"}
#: What JupyterLab writes back on open (the project kernel of `make kernel`; see scripts/notebook_metadata.py).
KERNELSPEC = {"display_name": "Python 3 (etnapatrol)", "language": "python", "name": "etnapatrol"}


def _read(name: str):
    return nbformat.read(NOTEBOOKS_DIR / f"{name}.ipynb", as_version=4)


# ---------------------------------------------------------------------------------- hygiene


def test_the_notebooks_are_the_study_notebooks():
    assert sorted(p.stem for p in NOTEBOOKS_DIR.glob("*.ipynb")) == sorted(study.NOTEBOOKS)


def _stripped_with_one_parameters_cell(name: str):
    """The notebook, checked valid, without outputs and with one cell tagged 'parameters';
    returns (notebook, index of that cell)."""
    nb = _read(name)
    nbformat.validate(nb)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, f"{name}: outputs not stripped"
    tagged = [i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", [])]
    assert len(tagged) == 1, f"{name}: exactly one cell must be tagged 'parameters'"
    return nb, tagged


@pytest.mark.parametrize("name", study.NOTEBOOKS)
def test_hygiene(name):
    nb, tagged = _stripped_with_one_parameters_cell(name)
    first_code = next(i for i, c in enumerate(nb.cells) if c.cell_type == "code")
    assert tagged[0] == first_code, f"{name}: the parameters cell must be the first code cell"
    values = {}
    for node in ast.parse(nb.cells[tagged[0]].source).body:
        assert isinstance(node, ast.Assign), f"{name}: the parameters cell holds assignments only"
        values[node.targets[0].id] = ast.literal_eval(node.value)
    assert REQUIRED_PARAMETERS <= set(values)
    assert values["budget"] == "smoke" and values["workers"] == 1 and values["device"] == "cpu"
    assert values["progress"] is True  # on in JupyterLab; reproduce injects False
    if name in study.MAP_PARAMETERS:
        assert values["map"] == study.MAP_PARAMETERS[name]


@pytest.mark.parametrize("name", study.NOTEBOOKS)
def test_committed_with_the_metadata_jupyterlab_writes_back(name):
    """kernelspec and language_info as JupyterLab fills them in on open, so that saving changes
    nothing (tests/test_lab_save.py checks the round trip through a Jupyter server)."""
    from ipykernel.ipkernel import IPythonKernel

    metadata = _read(name).metadata
    assert metadata["kernelspec"] == KERNELSPEC
    expected = dict(IPythonKernel.language_info)
    info = dict(metadata["language_info"])
    # the patch release is the committer's venv's; the minor one is the lock's
    assert info.pop("version").split(".")[:2] == expected.pop("version").split(".")[:2]
    assert info == expected


def test_notebooks_are_stripped_as_make_strip_leaves_them():
    """`make strip` would change nothing: no outputs, no execution counts, ids and tags kept."""
    paths = [str(NOTEBOOKS_DIR / f"{n}.ipynb") for n in study.NOTEBOOKS]
    nbstripout = Path(sys.executable).with_name("nbstripout")
    proc = subprocess.run([str(nbstripout), "--keep-id", "--verify", *paths], capture_output=True, text=True)
    assert proc.returncode == 0, f"run `make strip`: {proc.stdout}{proc.stderr}"


@pytest.mark.parametrize("name", study.NOTEBOOKS)
def test_notebooks_hold_no_logic_of_their_own(name):
    """After the parameters, only library calls: no functions, classes, loops or comprehensions."""
    for cell in _read(name).cells:
        if cell.cell_type != "code":
            continue
        for node in ast.walk(ast.parse(cell.source)):
            assert not isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.Lambda, ast.For, ast.While, ast.With,
                                         ast.ListComp, ast.DictComp, ast.SetComp, ast.GeneratorExp)), \
                f"{name}: move this logic into etnapatrol.study:\n{cell.source}"
        for node in ast.parse(cell.source).body:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                module = node.module if isinstance(node, ast.ImportFrom) else node.names[0].name
                assert module.startswith("etnapatrol"), f"{name} imports {module}"


@pytest.mark.parametrize("name", study.NOTEBOOKS)
def test_each_thesis_figure_has_its_markdown_cell(name):
    text = "\n".join(c.source for c in _read(name).cells if c.cell_type == "markdown")
    for spec in study.figures_of(name):
        if spec.id.startswith("beyond"):
            continue
        label = f"Table {spec.id[5:]}" if spec.is_table else f"Fig. {spec.id}"
        assert label in text, f"{name}: no markdown cell for {label}"
        assert "**Thesis:**" in text and "**Ours:**" in text


# ---------------------------------------------------------------------------------- execution


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    env = {"IPYTHONDIR": str(root / "ipython"), "MPLCONFIGDIR": str(root / "mpl")}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    yield root
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture(scope="module")
def smoke_manifest(scratch):
    return reproduce.reproduce("smoke", results_dir=scratch / "results", runs_dir=scratch / "runs", workers=1,
                               log=None)


@pytest.mark.notebooks
def test_every_notebook_runs_at_smoke_and_makes_its_figures(smoke_manifest, scratch):
    results = scratch / "results"
    assert smoke_manifest["missing"] == []
    assert set(study.THESIS_FIGURE_IDS) <= set(smoke_manifest["figures"])
    for nb in study.NOTEBOOKS:
        assert smoke_manifest["notebooks"][nb]["status"] == "ok"
        assert (results / "executed" / f"{nb}.ipynb").exists()
        records = study.read_records(results, nb)
        for spec in study.figures_of(nb):
            assert spec.id in records, f"{nb} did not publish {spec.id}"
            for path in spec.paths(results):
                assert path.stat().st_size > (5000 if path.suffix == ".png" else 100), path
            assert records[spec.id]["budget"] == "smoke"
    readme = (results / "README.md").read_text()
    for spec in study.FIGURES.values():
        assert spec.relpath() in readme
    assert json.loads((results / "manifest.json").read_text())["commit"]


@pytest.mark.notebooks
def test_executed_notebooks_show_the_comparison(smoke_manifest, scratch):
    nb = nbformat.read(scratch / "results" / "executed" / "03_dqn_vs_ddqn.ipynb", as_version=4)
    html = "".join(o.get("data", {}).get("text/html", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert "DDQN: kappa (max)" in html and "data:image/png;base64," in html
    injected = [c for c in nb.cells if "injected-parameters" in c.metadata.get("tags", [])]
    assert len(injected) == 1 and "budget = \"smoke\"" in injected[0].source


@pytest.mark.notebooks
def test_nbval_lax_over_smoke_copies(smoke_manifest, scratch):
    """nbval runs the notebooks again as pytest items (the run cache makes training free)."""
    from papermill.iorw import load_notebook_node
    from papermill.parameterize import parameterize_notebook

    copies = scratch / "nbval"
    copies.mkdir()
    for name in study.NOTEBOOKS:
        nb = parameterize_notebook(load_notebook_node(str(NOTEBOOKS_DIR / f"{name}.ipynb")), {"budget": "smoke", "results_dir": str(scratch / "nbval-results"),
                                                 "runs_dir": str(scratch / "runs"), "progress": False})
        nbformat.write(nb, copies / f"{name}.ipynb")
    env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1"}
    # the generic kernel of this Python: the notebooks' own (etnapatrol) needs `make kernel`
    proc = subprocess.run([sys.executable, "-m", "pytest", "--nbval-lax", "--nbval-kernel-name", "python3", "-q",
                           "-p", "no:cacheprovider",
                           "--rootdir", str(copies), "--nbval-cell-timeout", "600", str(copies)],
                          cwd=copies, env=env, capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert " passed" in proc.stdout and "failed" not in proc.stdout


@pytest.mark.notebooks
def test_every_figure_again_from_the_run_records_alone(smoke_manifest, scratch):
    """A clone without runs/: `reproduce --from-records` trains nothing and makes every figure
    from the run records the smoke reproduction wrote under results/records/runs/, with the same
    numbers."""
    results = scratch / "results"
    records = sorted(p.name for p in (results / "records" / "runs").iterdir() if p.name != "sb3")
    assert records and all((results / "records" / "runs" / h / "done.json").is_file() for h in records)
    assert not any((results / "records" / "runs" / h / "agent.pt").exists() for h in records)
    sb3 = list((results / "records" / "runs" / "sb3").iterdir())  # 06's PPO and A2C runs
    assert sb3 and all((p / "done.json").is_file() and not (p / "model.zip").exists() for p in sb3)
    size = sum(f.stat().st_size for f in (results / "records" / "runs").rglob("*") if f.is_file())
    print(f"{len(records)} run records and {len(sb3)} SB3 records: {size / 1e6:.2f} MB")
    before = {nb: study.read_records(results, nb) for nb in study.NOTEBOOKS}
    empty_runs = scratch / "no-runs"
    manifest = reproduce.reproduce("smoke", results_dir=results, runs_dir=empty_runs, workers=1,
                                   from_records=True, log=None)
    assert manifest["missing"] == [] and all(n["status"] == "ok" for n in manifest["notebooks"].values())
    assert not any(p.is_dir() for p in empty_runs.iterdir())  # nothing trained
    after = {nb: study.read_records(results, nb) for nb in study.NOTEBOOKS}
    for nb in study.NOTEBOOKS:
        for fig_id, entry in before[nb].items():
            if fig_id.startswith("beyond.cost"):  # measures this machine's time
                continue
            assert after[nb][fig_id].get("ours") == entry.get("ours"), f"{nb} {fig_id}"


@pytest.mark.notebooks
def test_a_missing_record_is_an_error_that_names_the_runs(scratch, tmp_path):
    with pytest.raises(RuntimeError, match="have no record under .*run without --from-records"):
        reproduce.reproduce("smoke", only=["03"], results_dir=tmp_path / "results", runs_dir=tmp_path / "runs",
                            workers=1, from_records=True, log=None)


@pytest.mark.notebooks
def test_reproduce_on_a_local_ray_trains_the_same_runs_to_the_same_results(smoke_manifest, scratch):
    """`etnapatrol reproduce --budget smoke --backend ray` as a user types it: a local Ray of two
    CPUs started by the command, every notebook's runs as Ray tasks; then the same run folders
    (hashes) as the local smoke reproduction above, with the same learning in each."""
    import numpy as np

    from etnapatrol.runs.store import TIMING_COLUMNS, read_episodes

    out = scratch / "ray"
    env = {**os.environ, "MPLBACKEND": "Agg", "ETNAPATROL_PROGRESS": "0"}
    proc = subprocess.run([sys.executable, "-m", "etnapatrol", "reproduce", "--budget", "smoke", "--backend", "ray",
                           "--workers", "2", "--results-dir", str(out / "results"), "--runs-dir", str(out / "runs")],
                          env=env, capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    manifest = json.loads((out / "results" / "manifest.json").read_text())
    assert manifest["missing"] == [] and set(manifest["figures"]) == set(smoke_manifest["figures"])
    trained = {p.name for p in (out / "runs").iterdir() if (p / "done.json").is_file()}
    local = {p.name for p in (scratch / "runs").iterdir() if (p / "done.json").is_file()}
    assert trained and trained <= local  # the local one's cache also holds runs of the nbval copies
    for run_hash in sorted(trained):
        a = read_episodes(out / "runs" / run_hash / "episodes.csv")
        b = read_episodes(scratch / "runs" / run_hash / "episodes.csv")
        for column in a:
            if column not in TIMING_COLUMNS:
                np.testing.assert_array_equal(a[column], b[column], err_msg=f"{run_hash} {column}")
