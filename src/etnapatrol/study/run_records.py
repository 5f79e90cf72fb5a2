"""Run records: the compact copy of each finished run under ``results/records/runs/<hash>/``.

A record is what the figures need of a run, small enough to commit: ``config.json``,
``episodes.csv``, ``evaluations.csv`` (the periodic held-out evaluations) and ``done.json`` (the
run folder's own files, so that a record opens as a finished :class:`~etnapatrol.runs.store.Run`),
and under ``derived/`` every result the notebooks computed from the run's weights (greedy
evaluations as ``.json`` + ``.npz``, replays of the best test episode, network layer tables,
preferred directions). The weights themselves stay in the gitignored ``runs/`` (the headline
policies are kept apart, in ``results/weights/``).

So the study renders from the records alone: :meth:`StudyContext.train
<etnapatrol.study.context.StudyContext.train>` takes a run from its record when one exists and
trains only the runs whose record is missing (``from_records=True``: none; a missing record is
an error), and :func:`derived` answers from the record what it has, computing (and recording)
only what it lacks, which needs the run's weights (a run known only by its record is trained
again for them, unless the study reads records only).
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..files import atomic_path
from ..runs.store import AGENT_FILE, CONFIG_FILE, DONE_FILE, EPISODES_FILE, EVALUATIONS_FILE, Run, rows_without_timing
from .records import jsonable

__all__ = [
    "RECORD_FILES",
    "RUN_RECORDS_DIR",
    "RecordMissingError",
    "derived",
    "derived_arrays",
    "derived_evaluation",
    "derived_json",
    "list_records",
    "open_record",
    "record_path",
    "write_record",
]

#: Where the run records go, under the results folder.
RUN_RECORDS_DIR = Path("records") / "runs"
#: The run folder's files a record copies (``done.json`` last: its presence makes it whole).
RECORD_FILES = (CONFIG_FILE, EPISODES_FILE, EVALUATIONS_FILE, DONE_FILE)
_DERIVED = "derived"


class RecordMissingError(RuntimeError):
    """A figure needs a run (or a result of its weights) that neither a record nor ``runs/`` has."""


def record_path(results_dir: str | Path, run_hash: str) -> Path:
    """The record folder of a run: ``<results_dir>/records/runs/<hash>``."""
    return Path(results_dir) / RUN_RECORDS_DIR / run_hash


def write_record(run: Run, results_dir: str | Path) -> Path:
    """Copy a finished run's small files into its record (each atomically, ``done.json`` last);
    a record already whole of this training is left as it is. Returns the record folder.

    A record of another training of the same config (its episodes differ, timing columns aside:
    the run folder was trained again by a version of the package that learns otherwise) is
    replaced, results of its weights included: they were not these weights'. A retraining that
    learned the same episodes keeps the record and its results."""
    if not run.is_done:
        raise ValueError(f"run {run.hash} is not finished: only finished runs have records")
    folder = record_path(results_dir, run.hash)
    if folder.resolve() == run.path.resolve():
        return folder
    if (folder / DONE_FILE).is_file():
        if rows_without_timing(folder / EPISODES_FILE) == rows_without_timing(run.path / EPISODES_FILE):
            return folder
        shutil.rmtree(folder)  # another training's record: its files and derived results go
    folder.mkdir(parents=True, exist_ok=True)
    for name in RECORD_FILES:
        source = run.path / name
        if source.is_file():
            with atomic_path(folder / name) as tmp:
                shutil.copyfile(source, tmp)
    return folder


def open_record(results_dir: str | Path, config: Any) -> Run | None:
    """The run of ``config`` as its record (a finished Run without weights), or None."""
    folder = record_path(results_dir, config.run_hash())
    if not (folder / DONE_FILE).is_file():
        return None
    return Run(folder, config)


def list_records(results_dir: str | Path) -> list[dict[str, Any]]:
    """One row per run record under ``results_dir`` (SB3 records aside): hash, map, preset, obs,
    budget, seed, episodes, and the study experiment it is (None for a run of its own)."""
    from ..runs.config import RunConfig
    from .experiments import EXPERIMENTS

    root = Path(results_dir) / RUN_RECORDS_DIR
    if not root.is_dir():
        return []
    rows = []
    for folder in sorted(p for p in root.iterdir() if (p / DONE_FILE).is_file()):
        data = json.loads((folder / CONFIG_FILE).read_text())
        config = RunConfig.from_dict(data.get("run", data))
        experiment = next((name for name, e in EXPERIMENTS.items()
                           if config.run_hash() in {c.run_hash() for c in e.run_configs(config.budget, [config.seed])}),
                          None)
        with open(folder / EPISODES_FILE) as f:
            episodes = max(0, sum(1 for _ in f) - 1)
        rows.append({"hash": folder.name, "map": str(config.env.get("map")), "preset": config.preset,
                     "obs": config.env.get("obs"), "budget": config.budget.name, "seed": config.seed,
                     "episodes": episodes, "experiment": experiment})
    return rows


def _record_of(run: Any) -> Path | None:
    return getattr(run, "record", None)


def _key(name: str, parameters: Mapping[str, Any]) -> str:
    """A file stem for a derived result: its name and a digest of its parameters (sorted JSON)."""
    text = json.dumps(dict(parameters), sort_keys=True, default=str)
    return f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:10]}"


def derived(run: Any, name: str, parameters: Mapping[str, Any], compute: Callable[[Any], Any],
            save: Callable[[Any, Path], None], load: Callable[[Path], Any], suffix: str,
            retrain: bool = True) -> Any:
    """A result of ``run``'s weights: read from its record's ``derived/`` when there, else
    ``compute(run_with_weights)`` and written there for next time.

    ``run.record`` (set by the study context) names the record folder; a run without one just
    computes. A run that came from its record has no weights: ``run.weights_source()`` (set by
    the study context unless it reads records only) trains it again into ``runs/`` (the same
    config and seed: the same run) and returns it; without one, or with ``retrain=False``, this
    raises :class:`RecordMissingError`.
    """
    record = _record_of(run)
    path = None
    if record is not None:
        path = Path(record) / _DERIVED / f"{_key(name, parameters)}{suffix}"
        if path.is_file():
            return load(path)
    source = run
    weights = Path(getattr(run, "weights_path", Path(run.path) / AGENT_FILE))
    if not weights.is_file():
        source_of_weights = getattr(run, "weights_source", None) if retrain else None
        if source_of_weights is None:
            raise RecordMissingError(
                f"run {run.hash}: its record has no {name} for {dict(parameters)} and there are no weights "
                f"to compute it from (no {weights}); run without --from-records, which trains it again")
        source = source_of_weights()
    value = compute(source)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        save(value, path)
    return value


def derived_json(run: Any, name: str, parameters: Mapping[str, Any], compute: Callable[[Any], Any]) -> Any:
    """:func:`derived` for a JSON value (lists, dicts, numbers, strings)."""
    def save(value: Any, path: Path) -> None:
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps(jsonable(value), indent=1) + "\n")

    return derived(run, name, parameters, compute, save, lambda p: json.loads(p.read_text()), ".json")


def derived_arrays(run: Any, name: str, parameters: Mapping[str, Any],
                   compute: Callable[[Any], Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """:func:`derived` for a few named arrays (one compressed ``.npz``)."""
    def save(value: Mapping[str, np.ndarray], path: Path) -> None:
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, **value)

    def load(path: Path) -> dict[str, np.ndarray]:
        with np.load(path) as data:
            return {k: data[k] for k in data.files}

    return derived(run, name, parameters, compute, save, load, ".npz")


def derived_evaluation(run: Any, parameters: Mapping[str, Any], compute: Callable[[Any], Any],
                       retrain: bool = True) -> Any:
    """:func:`derived` for an :class:`~etnapatrol.measures.evaluation.EvaluationResult` (its JSON and its
    maps as ``.npz``: :meth:`~etnapatrol.measures.evaluation.EvaluationResult.save` / ``load``)."""
    from ..measures.evaluation import EvaluationResult

    def save(result: Any, path: Path) -> None:
        result.save(path, atomic=True)

    return derived(run, "evaluation", parameters, compute, save, EvaluationResult.load, ".json", retrain=retrain)
