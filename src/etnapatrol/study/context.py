"""The notebook context: :func:`setup` opens a notebook's :class:`StudyContext` (budget, seeds,
folders, workers, device, a user's map), which trains the notebook's runs through the run cache,
publishes its figures with their records and keeps the headline weights, which
:func:`load_kept_policy` reads back."""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .experiments import (BUDGET_RANK, EXPERIMENTS, MAP_PARAMETERS, NOTEBOOK_EXPERIMENTS,
                          NOTEBOOK_FIRST_SEED_EXPERIMENTS, SWEEPS, Experiment, eval_episodes, few_seeds)
from .figures import check_notebook, figure_spec
from .records import Published, read_records, record_figure, shown_path
from .run_records import RecordMissingError, open_record, record_path, write_record

__all__ = [
    "KEPT_POLICY_FORMAT",
    "StudyContext",
    "load_kept_policy",
    "save_kept_policy",
    "setup",
]


def _set_torch_threads(n: int = 1) -> None:
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency
        return
    torch.set_num_threads(int(n))


def _resolve_dir(path: str | os.PathLike, base: str | os.PathLike | None = None) -> Path:
    p = Path(os.path.expanduser(str(path)))
    if not p.is_absolute() and base is not None:
        p = Path(base) / p
    return p.resolve()


@dataclass
class StudyContext:
    """What a notebook runs at: its name, budget, seeds, folders, workers and device.

    Build it with :func:`setup` from the notebook's ``parameters`` cell.
    """

    notebook: str
    """The notebook's name (one of :data:`NOTEBOOKS`); it may publish only its own figures."""
    budget: str
    """Training budget of every run (``smoke``, ``quick``, ``thesis``; SPEC §5)."""
    seeds: tuple[int, ...]
    """Training seeds; each experiment trains one run per seed."""
    results_dir: Path
    """Where ``figures/``, ``tables/``, ``records/`` and ``weights/`` go."""
    runs_dir: Path
    """The run cache shared by all notebooks (:mod:`etnapatrol.runs.training`)."""
    workers: int = 1
    """Parallel training processes, one torch thread each."""
    device: str = "cpu"
    """Torch device of the agents (``cpu``, ``cuda``, ``auto``); not ``cpu`` changes the run hashes."""
    progress: bool = False
    """Show one progress bar per training cell (the notebooks' ``progress`` parameter: on in
    JupyterLab; ``etnapatrol reproduce`` sets it off unless ``--progress``, since papermill keeps
    every refresh of a bar in the executed notebook)."""
    map: str | None = None
    """A user's map (name or folder) in place of the thesis' map of :data:`MAP_PARAMETERS`, or
    None. Its figures and kept weights go to ``<results_dir>/executed/map-<name>/``, never over
    the study's own."""
    backend: str = "local"
    """Where the runs train (:func:`etnapatrol.runs.executors.make_executor`): ``local`` processes or
    ``ray`` (one Ray task per run)."""
    address: str | None = None
    """With ``backend="ray"``: the cluster's address (``"auto"``, ``HOST:PORT``), or None for a
    local Ray of ``workers`` CPUs."""
    from_records: bool = False
    """Train nothing: every run comes from its record under ``records/runs/`` (a missing record,
    or a result the records lack, is an error); ``etnapatrol reproduce --from-records``."""
    records_dir: Path | None = None
    """Where the run records are read from (``<records_dir>/records/runs/``): the committed
    ``results/`` while the figures go to a scratch ``results_dir``
    (``etnapatrol reproduce --from-records --records DIR``); None: :attr:`output_dir`."""

    @property
    def map_name(self) -> str:
        """The label of the notebook's own map: the user's map folder name, else the thesis' map."""
        if self.map is None:
            return MAP_PARAMETERS.get(self.notebook, "etna").capitalize()
        return Path(str(self.map)).name

    @property
    def output_dir(self) -> Path:
        """Where this context's figures, tables, records and weights go: ``results_dir``, or for a
        user's map ``results_dir/executed/map-<name>`` (git-ignored)."""
        if self.map is None:
            return self.results_dir
        return self.results_dir / "executed" / f"map-{self.map_name}"

    @property
    def figures_dir(self) -> Path:
        return self.results_dir / "figures"

    @property
    def tables_dir(self) -> Path:
        return self.results_dir / "tables"

    def eval_episodes(self, n_thesis: int = 20) -> int:
        return eval_episodes(self.budget, n_thesis)

    def run_configs(self, names: Iterable[str] | None = None, seeds: Sequence[int] | None = None) -> dict[str, list[Any]]:
        """experiment name -> its RunConfigs, one per seed; by default the notebook's experiments
        at its seeds, those of :data:`NOTEBOOK_FIRST_SEED_EXPERIMENTS` at the first :data:`FEW_SEEDS` (the
        plan that :func:`etnapatrol.study.reproduce.plan` lists)."""
        first_only = NOTEBOOK_FIRST_SEED_EXPERIMENTS.get(self.notebook, ()) if names is None and seeds is None else ()
        names = NOTEBOOK_EXPERIMENTS[self.notebook] if names is None else tuple(names)
        seeds = self.seeds if seeds is None else tuple(seeds)
        unknown = [n for n in names if n not in EXPERIMENTS]
        if unknown:
            raise KeyError(f"unknown experiments {unknown}; see etnapatrol.study.EXPERIMENTS")
        return {n: self._experiment(n).run_configs(self.budget, few_seeds(self.budget, seeds) if n in first_only
                                                   else seeds)
                for n in names}

    def _experiment(self, name: str) -> Experiment:
        """The experiment, on the user's map where it trains on the map the ``map`` parameter replaces."""
        experiment = EXPERIMENTS[name]
        if self.map is not None and experiment.map == MAP_PARAMETERS.get(self.notebook):
            return dataclasses.replace(experiment, map=str(self.map))
        return experiment

    def train(self, names: Iterable[str] | None = None, seeds: Sequence[int] | None = None) -> dict[str, list[Any]]:
        """The runs of ``names`` (default: the notebook's); returns experiment name -> list of
        Runs (one per seed).

        A run finished in ``runs/`` is used as it is; else its record (``records/runs/<hash>``,
        :mod:`~etnapatrol.study.run_records`) stands for it; only the runs with neither are
        trained, all in one :func:`~etnapatrol.runs.executors.train_many` call so that ``workers``
        processes (or Ray) share them, and each gets its record. With ``from_records`` nothing
        trains: a run without a record is a :class:`RecordMissingError`.
        """
        from ..runs.executors import train_many
        from ..runs.store import Run
        from ..runs.training import apply_device

        configs = self.run_configs(names, seeds)
        device = None if self.device == "cpu" else self.device
        records_root = self.records_dir or self.output_dir
        chosen: dict[str, Any] = {}
        to_train: list[Any] = []
        for c in (c for cs in configs.values() for c in cs):
            c = apply_device(c, device)
            h = c.run_hash()
            if h in chosen:
                continue
            local = Run(self.runs_dir / h, c)
            record = None if local.is_done else open_record(records_root, c)
            if local.is_done or record is not None:
                chosen[h] = local if local.is_done else record
            elif self.from_records:
                chosen[h] = None
            else:
                to_train.append(c)
        missing = [h for h, r in chosen.items() if r is None]
        if missing:
            raise RecordMissingError(
                f"{len(missing)} run(s) of {self.notebook} at budget {self.budget} have no record under "
                f"{records_root / 'records' / 'runs'}: {', '.join(missing)}; run without --from-records to "
                f"train them")
        # A finished run never resumes: its checkpoint (the largest file of the folder) goes.
        for run in train_many(to_train, self.runs_dir, workers=self.workers, backend=self.backend,
                              address=self.address, progress=self.progress, keep_checkpoint=False):
            chosen[run.hash] = run
        for run in chosen.values():
            if run.path.parent != (records_root / "records" / "runs"):
                write_record(run, self.output_dir)   # a trained run's record goes beside its figures
                run.record = record_path(self.output_dir, run.hash)
                continue
            if not self.from_records:  # known by its record only: its weights, when needed, by training
                run.weights_source = functools.partial(self._train_again, run.config)
            run.record = record_path(records_root, run.hash)
        out: dict[str, list[Any]] = {}
        for name, cs in configs.items():
            out[name] = [chosen[apply_device(c, device).run_hash()] for c in cs]
        return out

    def _train_again(self, config: Any) -> Any:
        """Train a run known only by its record (for a result of its weights that the record lacks)."""
        from ..runs.executors import train_many

        run, = train_many([config], self.runs_dir, workers=1, progress=self.progress, keep_checkpoint=False)
        return run

    def publish(self, fig_id: str, figure: Any = None, *, ours: Mapping[str, Any] | None = None,
                note: str | None = None, table: Any = None,
                seeds: Sequence[int] | Mapping[str, Sequence[int]] | None = None) -> "Published":
        """Save ``figure`` (a matplotlib Figure) or ``table`` (a :class:`~etnapatrol.plotting.Table`)
        under the registry name of ``fig_id``, record it with ``ours`` beside the thesis' numbers,
        and return an object that shows both in Jupyter."""
        spec = figure_spec(fig_id)
        if spec.notebook != self.notebook:
            raise ValueError(f"figure {fig_id} belongs to notebook {spec.notebook}, not {self.notebook}")
        from .. import plotting

        if (table is None) if spec.is_table else (figure is None):
            raise ValueError(f"{fig_id} is a {'table: pass table=plotting.Table(...)' if spec.is_table else 'figure: pass the matplotlib Figure'}")
        note = _override_note(fig_id, self.budget, note)
        root = self.output_dir
        kept = read_records(root, spec.notebook).get(fig_id)
        if kept is not None and BUDGET_RANK.get(kept.get("budget"), 1) > BUDGET_RANK.get(self.budget, 1):
            # Never overwrite a result of a larger budget (a notebook run as it is in JupyterLab
            # is at the smoke budget): this one goes to the git-ignored scratch folder.
            note = (f"{note + ' ' if note else ''}Kept the {kept['budget']}-budget result in "
                    f"{shown_path(root / spec.relpath(), self.results_dir)}; the {self.budget}-budget one "
                    f"shown here went to the scratch file named above.")
            root = root / "executed" / f"scratch-{self.budget}"
        if spec.is_table:
            plotting.write_table(table, root / "tables" / spec.file)
            image = root / "tables" / f"{spec.file}.png"
        else:
            image = plotting.save_figure(figure, root / "figures" / spec.file)
        entry = record_figure(fig_id, root, ours=ours, budget=self.budget,
                              seeds=list(self.seeds) if seeds is None else seeds, note=note)
        return Published(spec, entry, image, table, self.results_dir)

    def keep_weights(self, name: str, runs: Sequence[Any], which: str = "best", *,
                     retrain: bool = False) -> list[Path]:
        """Save the greedy network of a headline setting's runs (the ``best``-reward weights, as
        the thesis keeps) to ``results/weights/`` (a few MB, committed with the results) and list
        them in ``records/<notebook>.weights.json``; :func:`load_kept_policy` reads one back.

        A run known by its record alone has no weights: its committed file is kept when it is
        that run's, and none is written otherwise, unless ``retrain=True`` trains the run again
        for them (at the ``quick`` budget, hours on a CPU without bf16 instructions)."""
        root = self.output_dir
        listing_path = root / "records" / f"{self.notebook}.weights.json"
        listing = json.loads(listing_path.read_text(encoding="utf-8")) if listing_path.exists() else {}
        if any(BUDGET_RANK.get(r.get("budget"), 1) > BUDGET_RANK.get(self.budget, 1)
               for r in read_records(root, self.notebook).values()):
            # The notebook's committed results are a larger budget's (see publish): these weights
            # are not theirs. Read from the figure records, not from the listing: a kept file names
            # its budget, so one of another budget (a thesis-budget seed kept beside the quick
            # study) neither collides with these nor says which budget the results are.
            root = root / "executed" / f"scratch-{self.budget}"
            listing_path = root / "records" / f"{self.notebook}.weights.json"
            listing = json.loads(listing_path.read_text(encoding="utf-8")) if listing_path.exists() else {}
        folder = root / "weights"
        folder.mkdir(parents=True, exist_ok=True)
        listing_path.parent.mkdir(parents=True, exist_ok=True)
        out = []
        for run in runs:
            target = folder / f"{name}-{self.budget}-seed{run.config.seed}-{which}.pt"
            if not (run.path / "agent.pt").is_file():  # a run from its record: no weights to keep
                kept = listing.get(target.name, {})
                if target.is_file() and kept.get("run") == run.hash and kept.get("weights") == which:
                    out.append(target)  # kept already, from these weights
                    continue
                if not retrain or root != self.output_dir or getattr(run, "weights_source", None) is None:
                    # A record holds no weights: nothing to keep from it. Where the committed weights
                    # are a larger budget's (root is the scratch folder), none are needed either;
                    # from the records alone, the committed kept policies are the ones there are.
                    continue
                run = run.weights_source()
            save_kept_policy(run, target, name, which)
            rel = str(target.relative_to(root))
            listing[target.name] = {"experiment": name, "run": run.hash, "budget": self.budget,
                                    "seed": run.config.seed, "weights": which, "file": rel,
                                    "bytes": target.stat().st_size}
            out.append(target)
        listing_path.write_text(json.dumps(listing, indent=2) + "\n", encoding="utf-8")
        return out

    def show(self, fig_id: str) -> "Published | str":
        """A figure another notebook made (e.g. the Alps maps of notebook 01 in notebook 05),
        with its record; a note when it has not been made yet."""
        spec = figure_spec(fig_id)
        if self.map is not None and spec.notebook != self.notebook:
            return (f"Fig. {fig_id} shows the thesis' map; run notebook {spec.notebook} with "
                    f"map={str(self.map)!r} to draw {self.map_name} the same way.")
        entry = read_records(self.results_dir, spec.notebook).get(fig_id)
        image = (self.tables_dir / f"{spec.file}.png") if spec.is_table else self.figures_dir / spec.file
        if entry is None or not image.exists():
            return f"Fig. {fig_id} is made by notebook {spec.notebook}; run it first."
        return Published(spec, entry, image, None, self.results_dir)


#: Format tag of the files :meth:`StudyContext.keep_weights` writes.
KEPT_POLICY_FORMAT = "etnapatrol-kept-policy-1"


def save_kept_policy(run: Any, target: str | os.PathLike, experiment: str, which: str = "best") -> Path:
    """Write ``run``'s ``which`` weights (its greedy network, a few MB) to ``target`` as a kept
    policy, atomically: what :func:`load_kept_policy` reads back, with the run's config and hash."""
    import torch

    target = Path(target)
    agent = run.load_agent(which)
    payload = {"format": KEPT_POLICY_FORMAT, "experiment": experiment, "run": run.hash, "weights": which,
               "run_config": run.config.to_dict(),
               "state_dict": {k: v.detach().cpu() for k, v in agent.q_net.state_dict().items()}}
    tmp = target.with_suffix(".pt.tmp")
    torch.save(payload, tmp)
    os.replace(tmp, target)
    return target


def load_kept_policy(path: str | os.PathLike) -> Any:
    """The greedy policy saved by :meth:`StudyContext.keep_weights` (``results/weights/*.pt``),
    with the env it was trained on: returns ``(policy, env)``; ``policy.run_config``,
    ``policy.run_hash`` and ``policy.training_epsilon`` tell its run."""
    import torch

    from ..learning.agent import DQNAgent
    from ..runs.config import RunConfig

    data = torch.load(Path(path), map_location="cpu", weights_only=True)
    if not isinstance(data, dict) or data.get("format") != KEPT_POLICY_FORMAT:
        raise ValueError(f"{path} is not a kept policy of etnapatrol.study (format {KEPT_POLICY_FORMAT}); "
                         f"load run folders' agent.pt with DQNAgent.load instead")
    config = RunConfig.from_dict(data["run_config"])
    env = config.make_env()
    agent = DQNAgent(env, config.agent_config(), seed=config.seed)
    agent.q_net.load_state_dict(data["state_dict"])
    policy = agent.policy("last")
    policy.name = data["experiment"]
    # what the kept file says of its run: its config, hash and final training epsilon (the
    # ``thesis`` test protocol's epsilon; the fresh agent above has trained no episode)
    policy.run_config, policy.run_hash = config, data["run"]
    policy.training_epsilon = config.final_epsilon()
    return policy, env


def setup(notebook: str, *, budget: str = "smoke", seeds: Sequence[int] = (0,),
          results_dir: str | os.PathLike = "../results", runs_dir: str | os.PathLike | None = None,
          workers: int = 1, device: str = "cpu", base_dir: str | os.PathLike | None = None,
          progress: bool = False, map: str | os.PathLike | None = None,  # noqa: A002
          backend: str = "local", address: str | None = None,
          from_records: bool | str | os.PathLike = False) -> StudyContext:
    """Open a notebook's :class:`StudyContext` from its parameters (checked here, once).

    ``results_dir`` and ``runs_dir`` may be relative to ``base_dir`` (default: the working
    directory, which is ``notebooks/`` under JupyterLab and papermill); ``runs_dir`` defaults to
    ``<results_dir>/../runs``. Sets one torch thread per worker process. ``progress`` shows one
    bar per training cell. ``map`` (notebooks of :data:`MAP_PARAMETERS` only) is a map name or
    folder in place of the thesis' map; the thesis' own map gives None (the study as committed).
    ``backend`` and ``address`` choose where the runs train (:func:`etnapatrol.runs.executors.train_many`);
    ``from_records`` trains nothing and takes every run from its record (:meth:`StudyContext.train`):
    ``True`` from ``<results_dir>/records/runs/``, a folder (relative to ``base_dir``) from
    ``<folder>/records/runs/``, e.g. the committed ``results/`` while the figures go elsewhere.
    """
    from ..runs.budgets import get_budget

    check_notebook(notebook)
    budget_name = get_budget(budget).name if not isinstance(budget, str) else budget
    get_budget(budget_name)  # a clear error for an unknown budget
    if isinstance(seeds, (int, np.integer)):
        seeds = (int(seeds),)
    seeds = tuple(int(s) for s in seeds)
    if not seeds or any(s < 0 for s in seeds):
        raise ValueError(f"seeds must be a non-empty list of integers >= 0, got {seeds!r}")
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    from ..runs.executors import make_executor

    make_executor(backend, workers=int(workers), address=address)  # a clear error for a bad choice
    results = _resolve_dir(results_dir, base_dir)
    runs = _resolve_dir(runs_dir, base_dir) if runs_dir else results.parent / "runs"
    for d in (results / "figures", results / "tables", results / "records", runs):
        d.mkdir(parents=True, exist_ok=True)
    user_map = _user_map(notebook, map, base_dir)
    records_dir = None
    if not isinstance(from_records, (bool, np.bool_)) and from_records is not None:
        records_dir = _resolve_dir(from_records, base_dir)
        if not (records_dir / "records" / "runs").is_dir():
            raise ValueError(f"from_records={str(from_records)!r}: {records_dir / 'records' / 'runs'} does not "
                             f"exist; give a results folder holding records/runs/ (the committed one is results/)")
    _set_torch_threads(1)
    return StudyContext(notebook, budget_name, seeds, results, runs, int(workers), str(device), bool(progress),
                        user_map, backend, address, bool(from_records), records_dir)


def _user_map(notebook: str, map_value: Any, base_dir: Any) -> str | None:
    """The ``map`` parameter checked: None for the thesis' map, else the map's name or its
    folder made absolute (papermill runs the kernel in ``notebooks/``)."""
    default = MAP_PARAMETERS.get(notebook)
    if map_value is None or str(map_value) == default:
        return None
    if default is None:
        raise ValueError(f"notebook {notebook} has no map parameter (its experiments need the thesis' maps); "
                         f"the notebooks with one are {', '.join(MAP_PARAMETERS)}")
    from ..problem.maps import load_map

    candidate = _resolve_dir(map_value, base_dir)
    value = str(candidate) if candidate.is_dir() else str(map_value)
    load_map(value)  # the map module's own one-line error for a missing or broken map
    return value


def _override_note(fig_id: str, budget: str, note: str | None) -> str | None:
    """``note``, plus a sentence when the budget itself sets the parameter a sweep figure varies
    (``smoke`` trains every run at batch 16: the batch-size curves are then one run)."""
    from ..runs.budgets import get_budget

    overrides = dict(get_budget(budget).agent_overrides)
    for sweep in SWEEPS.values():
        if fig_id in (sweep.training_figure, sweep.merit_figure) and sweep.parameter in overrides:
            extra = (f"At the {budget} budget every run trains at {sweep.parameter} = "
                     f"{overrides[sweep.parameter]} (the budget's override), so every point of this "
                     f"sweep is the same run.")
            return f"{note} {extra}" if note else extra
    return note
