"""Run the study notebooks with papermill and write ``results/manifest.json`` and ``results/README.md``.

``etnapatrol reproduce --budget quick`` (``make reproduce``) executes ``notebooks/01_...`` to
``06_...`` in order, each in a fresh ``python3`` kernel with a per-cell timeout, and keeps the
executed copies in ``results/executed/`` (git-ignored). Before running anything it checks every
parameter it will inject against the notebook's ``parameters`` cell
(``papermill.inspect_notebook``): papermill itself only warns about an unknown name, here it is an
error naming the closest parameter. Training runs are cached in the runs folder, so a second
reproduce, or one interrupted and started again, trains only what is missing.

Each notebook appends its figures, with the thesis' numbers and ours, to
``results/records/<notebook>.json`` (:func:`etnapatrol.study.record_figure`); :func:`write_manifest`
merges them with the commit, package versions and the notebooks' wall times.
"""

from __future__ import annotations

import ast
import difflib
import json
import os
import platform
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .experiments import BUDGET_NAMES, STUDY_SEEDS, notebook_run_configs
from .figures import FIGURES, NOTEBOOKS
from .records import anchor_rows, anchor_sentences, comparison_rows, jsonable, read_records
from .run_records import list_records, open_record

__all__ = [
    "CELL_TIMEOUTS",
    "NotebookFailedError",
    "NotebookRun",
    "ReproduceError",
    "check_parameters",
    "default_notebooks_dir",
    "default_runs_dir",
    "format_plan",
    "notebook_parameters",
    "plan",
    "plan_configs",
    "reproduce",
    "select_notebooks",
    "write_manifest",
    "write_readme",
]

#: Seconds one cell may run, per budget (a training cell of notebook 04 is the longest).
CELL_TIMEOUTS: dict[str, int | None] = {"smoke": 900, "quick": 4 * 3600, "study": None, "thesis": None}
KERNEL_NAME = "python3"
MANIFEST_FILE = "manifest.json"
README_FILE = "README.md"


class ReproduceError(ValueError):
    """A reproduce request that cannot run (unknown notebook, misspelled parameter, ...)."""


class NotebookFailedError(RuntimeError):
    """A notebook raised while it ran: the manifest and README are written (it is marked failed),
    and the executed copy keeps the traceback."""


@dataclass
class NotebookRun:
    """One executed notebook: its name, the executed copy, wall time and status."""

    name: str
    executed: Path
    wall_time_s: float
    status: str
    error: str | None = None

    def to_dict(self, root: Path) -> dict[str, Any]:
        return {"executed": _rel(self.executed, root), "wall_time_s": round(self.wall_time_s, 1),
                "status": self.status, "error": self.error}


def _rel(path: Path, root: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path(root).resolve()))
    except ValueError:
        return str(path)


def default_notebooks_dir() -> Path:
    """``notebooks/`` of the source checkout (this module is ``src/etnapatrol/study/reproduce.py``)."""
    return Path(__file__).resolve().parents[3] / "notebooks"


def select_notebooks(only: Iterable[str] | None = None) -> list[str]:
    """The notebooks to run, in study order: all, or those named in ``only`` (a full name like
    ``03_dqn_vs_ddqn``, its number ``03`` / ``3``, or its title part ``dqn_vs_ddqn``)."""
    if not only:
        return list(NOTEBOOKS)
    chosen = set()
    for item in only:
        for part in str(item).split(","):
            part = part.strip().removesuffix(".ipynb")
            if not part:
                continue
            matches = [nb for nb in NOTEBOOKS
                       if part == nb or part == nb[:2] or part.zfill(2) == nb[:2] or part == nb[3:]]
            if not matches:
                close = difflib.get_close_matches(part, [*NOTEBOOKS, *(nb[3:] for nb in NOTEBOOKS)], n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise ReproduceError(f"--only {part!r} names no notebook{hint} "
                                     f"(the notebooks are {', '.join(NOTEBOOKS)})")
            chosen.update(matches)
    return [nb for nb in NOTEBOOKS if nb in chosen]


def check_parameters(notebook_path: str | os.PathLike, parameters: Mapping[str, Any]) -> dict[str, Any]:
    """Raise :class:`ReproduceError` when a parameter is not in the notebook's ``parameters`` cell
    (papermill only warns), naming the closest one; returns the notebook's declared parameters."""
    import papermill

    path = Path(notebook_path)
    if not path.exists():
        raise ReproduceError(f"no notebook at {path}: run etnapatrol reproduce from a source checkout (the "
                             f"notebooks are not installed with the package) or pass --notebooks-dir")
    declared = papermill.inspect_notebook(str(path))
    if not declared:
        raise ReproduceError(f"{path.name} has no cell tagged 'parameters'; tag the cell that sets budget, seeds, "
                             f"results_dir, runs_dir, device and workers")
    for name in parameters:
        if name not in declared:
            close = difflib.get_close_matches(name, list(declared), n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise ReproduceError(f"{path.name} has no parameter {name!r}: {hint}its parameters are "
                                 f"{', '.join(declared)}")
    return declared


@contextmanager
def _ray_for_notebooks(backend: str, address: str | None, workers: int) -> Iterator[str | None]:
    """The Ray address the notebooks' kernels connect to: ``address`` as given, or a local Ray of
    ``workers`` CPUs started here for the whole command (one start, not one per notebook) and
    shut down when it ends. Nothing for the local backend."""
    if backend != "ray" or address is not None:
        yield address
        return
    from ..runs.executors import RayExecutor

    ray = RayExecutor(num_cpus=workers).connect()
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


@contextmanager
def _scratch_environment(threads: int = 1):
    """Kernel environment: scratch IPYTHONDIR and MPLCONFIGDIR (no user profile leaks into the
    results, no write outside the results), the Agg backend, and one BLAS/OpenMP thread per process."""
    keys = ("IPYTHONDIR", "MPLCONFIGDIR", "MPLBACKEND", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
            "PYDEVD_DISABLE_FILE_VALIDATION")
    saved = {k: os.environ.get(k) for k in keys}
    with tempfile.TemporaryDirectory(prefix="etnapatrol-reproduce-") as scratch:
        os.environ["IPYTHONDIR"] = str(Path(scratch) / "ipython")
        os.environ["MPLCONFIGDIR"] = str(Path(scratch) / "matplotlib")
        os.environ["MPLBACKEND"] = "Agg"
        os.environ["OMP_NUM_THREADS"] = str(threads)
        os.environ["MKL_NUM_THREADS"] = str(threads)
        os.environ["PYDEVD_DISABLE_FILE_VALIDATION"] = "1"
        try:
            yield Path(scratch)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v


def notebook_parameters(notebook: str, *, budget: str, results_dir: Path, runs_dir: Path, workers: int,
                        device: str, seeds: Sequence[int] | None = None,
                        extra: Mapping[str, Any] | None = None, backend: str = "local",
                        address: str | None = None,
                        from_records: bool | str | os.PathLike = False) -> dict[str, Any]:
    """The parameters reproduce injects into a notebook (``seeds`` only when given: each notebook
    has its own default, notebook 06 several). ``progress`` is always False: papermill would
    keep every refresh of the kernel's bars in the executed notebook; reproduce draws its own
    bar in the terminal instead (:class:`_PlanBar`). ``backend`` and ``address`` only when the runs
    train on Ray (the notebooks' defaults are the local processes)."""
    params: dict[str, Any] = {"budget": budget, "results_dir": str(results_dir), "runs_dir": str(runs_dir),
                              "workers": int(workers), "device": device, "progress": False}
    if backend != "local":
        params["backend"] = backend
        params["address"] = address
    if from_records:   # True, or the folder whose records/runs/ hold the records
        params["from_records"] = True if from_records is True else str(from_records)
    if seeds is not None:
        params["seeds"] = [int(s) for s in seeds]
    params.update(dict(extra or {}))
    return params


def default_runs_dir(results_dir: str | os.PathLike) -> Path:
    """The run cache beside the results folder: ``<results_dir>/../runs``."""
    return Path(results_dir).resolve().parent / "runs"


def reproduce(budget: str = "quick", *, only: Iterable[str] | None = None, workers: int = 1,
              backend: str = "local", address: str | None = None,
              from_records: bool | str | os.PathLike = False, results_dir: str | os.PathLike = "results", runs_dir: str | os.PathLike | None = None,
              notebooks_dir: str | os.PathLike | None = None, seeds: Sequence[int] | None = None,
              device: str = "cpu", cell_timeout: int | None | str = "budget",
              extra_parameters: Mapping[str, Any] | None = None, stop_on_error: bool = True,
              log: Callable[[str], None] | None = print, progress: bool | None = None) -> dict[str, Any]:
    """Execute the study notebooks at ``budget`` and write the manifest and README.

    ``progress`` (default: when stderr is a terminal, or ``ETNAPATROL_PROGRESS=1``) draws one bar
    in the terminal for the whole plan: runs done of runs planned, with the training run's
    episode, filtered reward, kappa and steps/s, read from the run folders while papermill runs.

    ``backend="ray"`` trains every run as a Ray task (:class:`etnapatrol.runs.executors.RayExecutor`):
    on the cluster at ``address`` (``"auto"``: the one this machine is a node of), or, with no
    address, on a local Ray of ``workers`` CPUs that this call starts once and shuts down at the
    end (the notebooks' kernels connect to it).

    ``seeds`` default to :data:`etnapatrol.study.STUDY_SEEDS` of the budget (five at ``quick``
    and ``thesis``; at ``smoke`` each notebook's own).

    Runs come from their records (``results/records/runs/``) where they have one: only the runs
    without a record train. ``from_records=True`` trains nothing (a missing record fails its
    notebook with the hashes to train); ``from_records=FOLDER`` reads the records from
    ``FOLDER/records/runs/`` (the committed ``results/``) while the figures go to ``results_dir``.

    Returns the manifest dict. A failing notebook stops the run (``stop_on_error``) after the
    manifest is written with what completed; :class:`ReproduceError` for requests that cannot
    start (unknown budget, notebook or parameter).
    """
    import papermill

    from ..runs.budgets import get_budget

    try:
        get_budget(budget)
    except ValueError as exc:
        raise ReproduceError(str(exc)) from None
    if budget not in BUDGET_NAMES:
        raise ReproduceError(f"--budget must be one of {', '.join(BUDGET_NAMES)}, got {budget!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ReproduceError(f"--workers must be a positive integer, got {workers!r}")
    if backend not in ("local", "ray"):
        raise ReproduceError(f"--backend must be local or ray, got {backend!r}")
    if address is not None and backend != "ray":
        raise ReproduceError("--address names a Ray cluster: use it with --backend ray")
    results = Path(results_dir).resolve()
    if from_records and from_records is not True:
        from_records = Path(from_records).resolve()
        if not (from_records / "records" / "runs").is_dir():
            raise ReproduceError(f"--records {from_records}: no records/runs/ there; give the results folder "
                                 f"that holds the run records (the committed one: results/)")
    runs = Path(runs_dir).resolve() if runs_dir else default_runs_dir(results)
    nb_dir = Path(notebooks_dir).resolve() if notebooks_dir else default_notebooks_dir()
    names = select_notebooks(only)
    if seeds is None:
        seeds = STUDY_SEEDS.get(budget)
    timeout = CELL_TIMEOUTS.get(budget) if cell_timeout == "budget" else cell_timeout
    say = log or (lambda _msg: None)

    plan = []
    for name in names:  # check every notebook before running any
        path = nb_dir / f"{name}.ipynb"
        params = notebook_parameters(name, budget=budget, results_dir=results, runs_dir=runs, workers=workers,
                                     device=device, seeds=seeds, extra=extra_parameters, backend=backend,
                                     address=address, from_records=from_records)
        check_parameters(path, params)
        plan.append((name, path, params))

    executed_dir = results / "executed"
    executed_dir.mkdir(parents=True, exist_ok=True)
    runs.mkdir(parents=True, exist_ok=True)
    done: list[NotebookRun] = []
    failure: BaseException | None = None
    from ..runs.progress import progress_enabled

    show = progress_enabled(True if progress is None else progress)
    bar = _PlanBar(_plan_runs(budget, names, seeds, runs, nb_dir, results), runs) if show else None
    if bar is not None and log is not None:
        def say(msg: str) -> None:  # the log lines above the bar, not through it
            with bar.bar.external_write_mode():
                log(msg)
    with _scratch_environment(threads=1), (bar if bar is not None else _nothing()), \
            _ray_for_notebooks(backend, address, workers) as ray_address:
        for name, path, params in plan:
            if backend == "ray":
                params = {**params, "address": ray_address}
            out = executed_dir / f"{name}.ipynb"
            if bar is not None:
                bar.notebook = name
            say(f"[reproduce] {name} at budget {budget} ...")
            start = time.perf_counter()
            try:
                papermill.execute_notebook(str(path), str(out), parameters=params, kernel_name=KERNEL_NAME,
                                           cwd=str(nb_dir), execution_timeout=timeout, progress_bar=False,
                                           log_output=False, request_save_on_cell_execute=True)
            except Exception as exc:  # noqa: BLE001 - reported in the manifest, then re-raised
                done.append(NotebookRun(name, out, time.perf_counter() - start, "failed", _short_error(exc)))
                say(f"[reproduce] {name} FAILED after {done[-1].wall_time_s:.0f} s: {done[-1].error}")
                failure = exc
                if stop_on_error:
                    break
                continue
            done.append(NotebookRun(name, out, time.perf_counter() - start, "ok"))
            say(f"[reproduce] {name} done in {done[-1].wall_time_s:.0f} s")
    manifest = write_manifest(results, budget=budget, notebook_runs=done, seeds=seeds)
    write_readme(results, manifest)
    say(f"[reproduce] wrote {results / MANIFEST_FILE} and {results / README_FILE}")
    if failure is not None:
        raise NotebookFailedError(f"notebook {done[-1].name} failed: {done[-1].error}; executed copy with the "
                                  f"traceback: {done[-1].executed}") from failure
    return manifest


@contextmanager
def _nothing():
    yield None


def _plan_runs(budget: str, names: Sequence[str], seeds: Sequence[int] | None, runs_dir: Path,
               notebooks_dir: Path, results_dir: Path | None = None) -> dict[str, int]:
    """run hash -> episodes, of every run the notebooks will use from ``runs_dir`` or train
    (:func:`plan`; runs taken from their records are not in it)."""
    from ..runs.budgets import get_budget

    episodes = get_budget(budget).episodes
    return {r["hash"]: episodes for r in plan(budget, only=names, seeds=seeds, runs_dir=runs_dir,
                                              notebooks_dir=notebooks_dir, results_dir=results_dir)
            if not r["recorded"]}


class _PlanBar:
    """reproduce's terminal bar: a thread that reads the run folders every few seconds (the
    notebooks train in papermill's kernel, out of reach): runs done (``done.json``) of runs
    planned, and the last row of the run being trained (the newest ``episodes.csv``)."""

    def __init__(self, runs: Mapping[str, int], runs_dir: Path, interval: float = 2.0):
        import threading

        from tqdm.auto import tqdm

        self.runs, self.runs_dir, self.interval = dict(runs), Path(runs_dir), interval
        self.notebook = ""
        self.bar = tqdm(total=len(self.runs), initial=self._done(), desc="reproduce", unit="run",
                        mininterval=0.5, dynamic_ncols=True)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _done(self) -> int:
        return sum((self.runs_dir / h / "done.json").exists() for h in self.runs)

    def _current(self) -> dict[str, str]:
        from ..runs.store import read_episodes

        training = [self.runs_dir / h / "episodes.csv" for h in self.runs
                    if not (self.runs_dir / h / "done.json").exists() and (self.runs_dir / h / "episodes.csv").exists()]
        if not training:
            return {"notebook": self.notebook}
        newest = max(training, key=lambda p: p.stat().st_mtime)
        ep = read_episodes(newest)
        if not len(ep["episode"]):
            return {"notebook": self.notebook, "run": newest.parent.name}
        return {"notebook": self.notebook, "run": newest.parent.name,
                "episode": f"{int(ep['episode'][-1])}/{self.runs[newest.parent.name]}",
                "filtered reward": f"{ep['filtered_reward'][-1]:.2f}", "kappa": f"{ep['kappa'][-1]:.2f}",
                "steps/s": f"{ep['sps'][-1]:.0f}"}

    def refresh(self) -> None:
        try:
            self.bar.n = self._done()
            self.bar.set_postfix(self._current(), refresh=False)
            self.bar.refresh()
        except (OSError, ValueError, KeyError, IndexError):  # a file being written: next time
            pass

    def _loop(self) -> None:
        while not self._stop.wait(self.interval):
            self.refresh()

    def __enter__(self) -> "_PlanBar":
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self.refresh()
        self.bar.close()


def plan_configs(budget: str = "quick", *, only: Iterable[str] | None = None,
                 seeds: Sequence[int] | None = None, notebooks_dir: str | os.PathLike | None = None
                 ) -> list[tuple[str, str, Any]]:
    """``(notebook, experiment, RunConfig)`` of every run a reproduce would train, in study order
    (a run shared by notebooks appears once per notebook). The seeds are
    :data:`etnapatrol.study.STUDY_SEEDS` of the budget, else a notebook's own default from its
    ``parameters`` cell, unless ``seeds`` is given."""
    import papermill

    from ..runs.budgets import get_budget

    b = get_budget(budget)
    nb_dir = Path(notebooks_dir).resolve() if notebooks_dir else default_notebooks_dir()
    if seeds is None:
        seeds = STUDY_SEEDS.get(budget)
    out = []
    for name in select_notebooks(only):
        declared = papermill.inspect_notebook(str(nb_dir / f"{name}.ipynb"))
        nb_seeds = list(seeds) if seeds is not None else list(ast.literal_eval(declared["seeds"]["default"]))
        for experiment, configs in notebook_run_configs(name, b, nb_seeds).items():
            out.extend((name, experiment, config) for config in configs)
    return out


def plan(budget: str = "quick", *, only: Iterable[str] | None = None, seeds: Sequence[int] | None = None,
         runs_dir: str | os.PathLike = "runs", notebooks_dir: str | os.PathLike | None = None,
         results_dir: str | os.PathLike | None = None) -> list[dict[str, Any]]:
    """What a reproduce would train, without running anything: per notebook, each experiment's
    runs (:func:`plan_configs`: hash, seed, cached or not: finished in ``runs_dir`` or recorded
    under ``results_dir``) and the environment steps still to train."""
    from ..runs.store import Run

    rows = []
    for name, experiment, config in plan_configs(budget, only=only, seeds=seeds, notebooks_dir=notebooks_dir):
        h = config.run_hash()
        recorded = results_dir is not None and open_record(results_dir, config) is not None
        done = recorded or Run(Path(runs_dir) / h, config).is_done
        rows.append({"notebook": name, "experiment": experiment, "seed": config.seed, "hash": h,
                     "cached": done, "recorded": recorded,
                     "env_steps": 0 if done else config.budget.episodes * config.budget.max_steps})
    return rows


def format_plan(rows: Sequence[Mapping[str, Any]]) -> str:
    """The plan as text: one line per run, shared runs once, and the totals."""
    seen: set[str] = set()
    lines = []
    for r in rows:
        shared = r["hash"] in seen
        seen.add(r["hash"])
        state = "shared" if shared else ("recorded" if r.get("recorded") else "cached" if r["cached"] else "train")
        lines.append(f"{r['notebook']:<26} {r['experiment']:<28} seed {r['seed']:<3} {r['hash']}  {state}")
    to_train = {r["hash"]: r for r in rows if not r["cached"]}
    steps = sum(r["env_steps"] for r in to_train.values())
    lines.append(f"{len(seen)} runs, {len(to_train)} to train ({steps:,} environment steps; plus the SB3 runs "
                 f"of 06_beyond)")
    return "\n".join(lines)


def _short_error(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    lines = [line for line in text if line.strip()]
    return (lines[-1] if lines else type(exc).__name__)[:500]


def _git_commit(root: Path) -> str | None:
    """``<commit>`` or ``<commit>-dirty`` of the checkout at ``root`` (results/ does not count)."""
    from ..runs.store import git_commit as git_state

    state = git_state(root)
    return None if state is None else state["commit"] + ("-dirty" if state["dirty"] else "")


def _versions() -> dict[str, str | None]:
    from importlib import metadata

    out: dict[str, str | None] = {"python": platform.python_version()}
    for pkg in ("etnapatrol", "numpy", "torch", "gymnasium", "matplotlib", "opencv-python-headless",
                "papermill", "stable-baselines3"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def write_manifest(results_dir: str | os.PathLike, *, budget: str | None = None,
                   notebook_runs: Sequence[NotebookRun] = (), seeds: Sequence[int] | None = None) -> dict[str, Any]:
    """Merge ``records/*.json`` into ``manifest.json``: every registry figure with its file (and
    whether it exists), notebook, budget, seeds, thesis value and ours; plus the commit, package
    versions and the notebooks' wall times (kept from an earlier manifest for notebooks not run now)."""
    results = Path(results_dir)
    path = results / MANIFEST_FILE
    old = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}
    notebooks = dict(old.get("notebooks", {}))
    for run in notebook_runs:
        notebooks[run.name] = {**run.to_dict(results), "budget": budget,
                               "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    records = read_records(results)
    figures = {}
    for fig_id, spec in FIGURES.items():
        rec = records.get(fig_id)
        files = [str(p.relative_to(results)) for p in spec.paths(results)]
        entry = {"id": fig_id, "file": spec.relpath(), "files": files, "notebook": spec.notebook,
                 "caption": spec.caption, "thesis_value": spec.thesis_value,
                 "thesis": jsonable(dict(spec.thesis_numbers)),
                 "exists": all((results / f).exists() for f in files)}
        if rec is not None:
            entry.update({k: rec.get(k) for k in ("budget", "seeds", "ours", "note", "created")})
        else:
            entry.update({"budget": None, "seeds": None, "ours": None, "note": None, "created": None})
        figures[fig_id] = entry
    weights: dict[str, Any] = {}
    for nb in NOTEBOOKS:
        listing = results / "records" / f"{nb}.weights.json"
        if listing.exists():
            weights.update(json.loads(listing.read_text(encoding="utf-8")))
    root = Path(__file__).resolve().parents[3]
    manifest = {
        "project": "etnapatrol",
        "budget": budget if budget is not None else old.get("budget"),
        "seeds": list(seeds) if seeds is not None else old.get("seeds"),
        # the commit the notebooks ran at: kept when this call regenerates none (e.g. new weights)
        "commit": _git_commit(root) if notebook_runs or "commit" not in old else old["commit"],
        "versions": _versions(),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "notebooks": {nb: notebooks[nb] for nb in NOTEBOOKS if nb in notebooks},
        "total_wall_time_s": round(sum(float(v.get("wall_time_s") or 0) for v in notebooks.values()), 1),
        "figures": figures,
        "weights": weights,
        "missing": [fid for fid, e in figures.items() if not e["exists"] or e["budget"] is None],
    }
    results.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(manifest, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return manifest


def _records_section(results: Path) -> list[str]:
    """The run records committed under ``records/runs/``: how many per budget, and the table of
    the thesis-budget ones (which ``reproduce --budget thesis`` does not train again)."""
    rows = list_records(results)
    if not rows:
        return []
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["budget"]] = counts.get(r["budget"], 0) + 1
    lines = ["## Run records", "",
             "Each run the figures use has a record under [records/runs/](records/runs/) (config, CSVs and "
             "what the figures need of its weights): " + ", ".join(f"{n} at `{b}`" for b, n in sorted(counts.items()))
             + ". `etnapatrol reproduce --from-records` redraws every figure from them without training; "
               "`etnapatrol reproduce` trains only the runs without one.", ""]
    thesis = [r for r in rows if r["budget"] == "thesis"]
    lines += ["Thesis-budget runs recorded (1500 episodes x 300 moves):", "",
              "| experiment | map | preset | obs | seed | episodes | run |", "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['experiment'] or '(not a study experiment)'} | {r['map']} | {r['preset']} | {r['obs']} | "
              f"{r['seed']} | {r['episodes']} | `{r['hash']}` |" for r in thesis] or ["| none yet | | | | | | |"]
    return lines + [""]


def write_readme(results_dir: str | os.PathLike, manifest: Mapping[str, Any]) -> Path:
    """``results/README.md``: every figure linked, at its budget, with the thesis-vs-ours numbers."""
    results = Path(results_dir)
    lines = ["# etnapatrol: the thesis' figures, regenerated", "",
             "Written by `etnapatrol reproduce` (`make reproduce` runs the `quick` budget); do not edit by hand.", ""]
    lines += [f"- commit `{manifest.get('commit')}`, written {manifest.get('written')}",
              f"- machine: {manifest.get('machine', {}).get('platform')}, {manifest.get('machine', {}).get('cpus')} CPUs",
              f"- total notebook wall time: {manifest.get('total_wall_time_s', 0) / 60:.1f} min", ""]
    lines += ["| notebook | budget | wall time | status |", "|---|---|---|---|"]
    for nb, info in manifest.get("notebooks", {}).items():
        lines.append(f"| `{nb}` | {info.get('budget')} | {float(info.get('wall_time_s') or 0) / 60:.1f} min | "
                     f"{info.get('status')} |")
    missing = manifest.get("missing") or []
    if missing:
        lines += ["", f"Not made yet: {', '.join(missing)}."]
    budgets = sorted({str(e.get('budget')) for e in manifest["figures"].values() if e.get("budget")})
    from ..runs.budgets import BUDGETS

    lines += ["", f"The figures stand at the budget(s): **{', '.join(budgets) or 'none yet'}**. "
                  f"`smoke`: seconds per run, a test of the pipeline, not a result; `quick`: {BUDGETS['quick']} "
                  f"per run, a fast pass that is not the thesis' algorithm budget; `thesis`: {BUDGETS['thesis']} "
                  "(Table 4.2). Each figure below names its own."]
    if manifest.get("weights"):
        lines += ["", "Kept weights of the headline policies "
                      "(`policy, env = etnapatrol.study.load_kept_policy(path)`):", ""]
        lines += [f"- [{w['file']}]({w['file']}): {w['experiment']}, {w['budget']} budget, seed {w['seed']}"
                  for w in manifest["weights"].values()]
    versions = manifest.get("versions") or {}
    lines += ["", "Versions: " + ", ".join(f"{k} {v}" for k, v in versions.items() if v), ""]
    lines += _records_section(results)
    headline = [(e, q, t, o) for e in manifest["figures"].values() if e.get("thesis") and e.get("budget")
                for q, t, o in comparison_rows(e) if t]
    if headline:
        lines += ["## The thesis' numbers beside ours", "",
                  "| figure | quantity | thesis | ours | budget |", "|---|---|---|---|---|"]
        lines += [f"| [{_title(e['id'])}](#{_anchor(e)}) | {q} | {t} | {o} | {e['budget']} |"
                  for e, q, t, o in headline]
        lines.append("")
    anchor = manifest["figures"].get("beyond.baselines")
    if anchor and anchor.get("budget"):
        lines += ["## The thesis and our agents beside the classical anchor", "",
                  "The thesis compares its agents with nothing. Here every learned agent stands beside the "
                  "classical policies on the same episodes (notebook 06, budget "
                  f"**{anchor['budget']}**, seeds {anchor.get('seeds')}; the thesis' tuned DDQN reports "
                  "kappa about 0.90 and T_eff about 83 on the agencies' Etna map, Fig. 5.29). Weighted "
                  "idleness is the stuck-proof figure of merit (lower is better; a stuck drone scores "
                  "about 300); the T_eff and idleness anchors are the best classical policies that cover "
                  "the whole area (kappa >= 0.95), since a T_eff can be won by not covering it. "
                  + anchor_sentences(anchor), "",
                  "| policy, map | kappa | T_eff | weighted idleness |", "|---|---|---|---|"]
        lines += [f"| {label} | " + " | ".join(cells) + " |" for label, cells in anchor_rows(anchor)]
        lines.append("")
    for nb in NOTEBOOKS:
        entries = [e for e in manifest["figures"].values() if e["notebook"] == nb]
        if not entries:
            continue
        lines += [f"## {nb}", ""]
        for e in entries:
            title = _title(e["id"])
            lines += [f"### {title}: {e['caption']}", ""]
            if not e.get("exists") or not e.get("budget"):
                lines += ["*not made yet*", ""]
                continue
            lines.append(f"Budget **{e['budget']}**, seeds {e.get('seeds')}.")
            lines.append("")
            if e["file"].endswith(".md"):
                lines.append(f"[{e['file']}]({e['file']}) · ![{title}]({e['file'][:-3]}.png)")
            else:
                lines.append(f"![{title}]({e['file']})")
            lines.append("")
            rows = comparison_rows(e)
            lines.append(f"Thesis: {e.get('thesis_value') or 'no number given'}.")
            if rows:
                lines += ["", "| quantity | thesis | ours |", "|---|---|---|"]
                lines += [f"| {q} | {t} | {o} |" for q, t, o in rows]
            if e.get("note"):
                lines += ["", str(e["note"])]
            lines.append("")
    path = results / README_FILE
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _title(fig_id: str) -> str:
    if fig_id.startswith("table"):
        return f"Table {fig_id[5:]}"
    return fig_id if fig_id.startswith("beyond") else f"Fig. {fig_id}"


def _anchor(entry: Mapping[str, Any]) -> str:
    """The GitHub anchor of a figure's heading in the README."""
    import re

    text = f"{_title(entry['id'])}: {entry['caption']}".lower()
    return re.sub(r"[^a-z0-9 _-]", "", text).replace(" ", "-")
