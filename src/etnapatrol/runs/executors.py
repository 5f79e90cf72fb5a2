"""Run executors: train many independent runs, here or on a Ray cluster.

:func:`train_many` takes run configs and an executor: ``backend="local"`` trains in this process
(``workers=1``) or in spawned processes (one torch thread each); ``backend="ray"`` submits one Ray
task per run (one CPU each) to a local Ray started on demand or to a cluster (``address``). Every
backend calls the same :func:`etnapatrol.runs.training.train`, so a run has the same hash and the same
result wherever it trains; finished runs are cache hits and a killed run resumes from its last
checkpoint. On the local backend, runs of one shape (seeds, a sweep's scalar arms) train stacked
in one process (:mod:`etnapatrol.runs.stacking`), to the same results. ``on_run`` hears of each
run as it finishes.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Mapping
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Callable

from .config import RunConfig
from .progress import PlanBar, progress_enabled
from .store import Run
from .stacking import DEFAULT_MAX_STACK, memory_share, stack_groups, train_stacked
from .training import apply_device, as_run_config, train

__all__ = [
    "BACKENDS",
    "Executor",
    "LocalExecutor",
    "RayExecutor",
    "TrainManyError",
    "make_executor",
    "stacking_enabled",
    "train_many",
]


class TrainManyError(RuntimeError):
    """Some runs of :func:`train_many` failed; the others finished and are cached.

    Attributes:
        failures: run hash -> the exception raised while training that run.
        runs: one entry per input config, in input order: the :class:`Run`, or None where it failed.
    """

    def __init__(self, failures: dict[str, BaseException], runs: list[Run | None]):
        self.failures = failures
        self.runs = runs
        done = sum(r is not None for r in runs)
        lines = [f"{len(failures)} of {len(runs)} runs failed ({done} finished and are cached):"]
        for run_hash, exc in failures.items():
            lines.append(f"  run {run_hash}: {type(exc).__name__}: {exc}")
        if any(type(exc).__name__ == "BrokenProcessPool" for exc in failures.values()):
            lines.append(
                "  a worker process died: out of memory, killed, or a script that calls train_many "
                "outside `if __name__ == \"__main__\":` (spawned workers import the main script)"
            )
        super().__init__("\n".join(lines))


#: In a train_many worker: a queue that receives one item per logged episode (for the bar).
_episode_queue: Any = None


def _init_worker(episode_queue: Any = None) -> None:
    """One torch thread per worker process: workers x threads must not oversubscribe the cores."""
    import torch

    global _episode_queue
    _episode_queue = episode_queue
    torch.set_num_threads(1)
    with contextlib.suppress(RuntimeError):
        torch.set_num_interop_threads(1)


def _send_note(note: dict[str, Any]) -> None:
    with contextlib.suppress(Exception):  # the bar is best effort: never fail a run for it
        _episode_queue.put_nowait(note)


def _train_group(configs: list[RunConfig], runs_dir: str | Path, kwargs: dict[str, Any], on_episode: Any) -> None:
    """One run with :func:`train`, or a group of runs of one shape with :func:`train_stacked`."""
    if len(configs) == 1:
        train(configs[0], runs_dir, progress=False, on_episode=on_episode, **kwargs)
    else:
        train_stacked(configs, runs_dir, progress=False, on_episode=on_episode, **kwargs)


def _train_in_worker(configs_data: list[dict[str, Any]], runs_dir: str, kwargs: dict[str, Any]) -> None:
    on_episode = _send_note if _episode_queue is not None else None
    _train_group([RunConfig.from_dict(c) for c in configs_data], runs_dir, kwargs, on_episode)


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    # ProcessPoolExecutor has no public way to stop running tasks: end its processes (taken
    # before shutdown, which forgets them).
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        with contextlib.suppress(Exception):
            process.terminate()
    for process in processes:
        with contextlib.suppress(Exception):
            process.join(timeout=10)


def _drain(episode_queue: Any) -> list[dict[str, Any]]:
    """The episode notes the workers have sent since the last call."""
    import queue

    notes = []
    with contextlib.suppress(queue.Empty, OSError, EOFError):
        while True:
            notes.append(episode_queue.get_nowait())
    return notes


class Executor:
    """Trains the pending runs of a plan: one interface, one backend a subclass.

    :meth:`run` trains every config of ``pending`` (run hash -> :class:`RunConfig`) into
    ``runs_dir/<hash>/`` with :func:`etnapatrol.runs.training.train` and the keyword arguments
    ``kwargs``; it reports each logged episode with ``bar.episode(note, running)`` and each ended
    run with ``bar.run_done(hash, failed)`` as soon as it ends, and puts the exception of each
    failed run into ``failures`` by hash (one failing run does not stop the others). ``groups``
    (lists of hashes of ``pending``, :func:`~etnapatrol.runs.stacking.stack_groups`) are the runs
    to train stacked; None: every run alone.
    """

    name = "executor"

    def run(self, pending: Mapping[str, RunConfig], runs_dir: Path, kwargs: dict[str, Any],
            failures: dict[str, BaseException], bar: PlanBar, groups: list[list[str]] | None = None) -> None:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class LocalExecutor(Executor):
    """Runs on this machine: in this process one after the other (``workers=1``, or a single run
    or group), else in ``workers`` spawned processes with one torch thread each (safe in
    notebooks); a group of runs of one shape trains stacked, in one process."""

    name = "local"

    def __init__(self, workers: int = 2):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be a positive integer, got {workers!r}")
        self.workers = workers

    def __repr__(self) -> str:
        return f"LocalExecutor(workers={self.workers})"

    def run(self, pending, runs_dir, kwargs, failures, bar, groups=None) -> None:
        groups = [[h] for h in pending] if groups is None else groups
        if self.workers == 1 or len(groups) <= 1:
            for group in groups:
                try:
                    _train_group([pending[h] for h in group], runs_dir, kwargs, bar.episode)
                except Exception as exc:  # noqa: BLE001 - reported by train_many with its hash
                    failures.update(_group_failures(group, runs_dir, pending, exc))
                for h in group:
                    bar.run_done(h, failed=h in failures)
        else:
            self._run_in_pool(pending, runs_dir, kwargs, failures, bar, groups)

    def _run_in_pool(self, pending, runs_dir, kwargs, failures, bar, groups) -> None:
        import multiprocessing
        from concurrent.futures import FIRST_COMPLETED, wait

        workers = self.workers
        context = multiprocessing.get_context("spawn")
        episode_queue = context.Queue()
        try:
            with ProcessPoolExecutor(
                max_workers=min(workers, len(groups)),
                mp_context=context,
                initializer=_init_worker,
                initargs=(episode_queue,),
            ) as pool:
                futures = {pool.submit(_train_in_worker, [pending[h].to_dict() for h in group],
                                       str(runs_dir), kwargs): group for group in groups}
                waiting = set(futures)
                try:
                    while waiting:
                        done_now, waiting = wait(waiting, timeout=1.0, return_when=FIRST_COMPLETED)
                        for note in _drain(episode_queue):
                            bar.episode(note, running=min(workers, len(waiting) + len(done_now)))
                        for future in done_now:
                            group = futures[future]
                            try:
                                future.result()
                            except Exception as exc:  # noqa: BLE001 - reported with its hash
                                failures.update(_group_failures(group, runs_dir, pending, exc))
                            for h in group:
                                bar.run_done(h, failed=h in failures)
                except BaseException:
                    # Interrupted (Ctrl-C, a notebook's stop button): stop the workers now rather
                    # than wait for their runs; each resumes from its last checkpoint next time.
                    _stop_workers(pool)
                    raise
        finally:
            episode_queue.close()


def _group_failures(group: list[str], runs_dir: Path, pending: Mapping[str, RunConfig],
                    exc: BaseException) -> dict[str, BaseException]:
    """The runs of a group that ``exc`` stopped: those not finished (a stack fails together)."""
    return {h: exc for h in group if len(group) == 1 or not Run(Path(runs_dir) / h, pending[h]).is_done}


#: The files of a finished run that a Ray task sends back to the driver (not the checkpoint: a
#: finished run never resumes), in the order they are written there (``done.json`` last).
_RUN_FILES_BACK = ("config.json", "episodes.csv", "evaluations.csv", "agent.pt", "done.json")


def _train_in_ray(config_data: dict[str, Any], runs_dir: str, kwargs: dict[str, Any],
                  episode_queue: Any) -> dict[str, bytes]:
    """One Ray task: train the run (resuming from its checkpoint if a first attempt died), then
    return its finished files so that the driver has them even without a shared file system."""
    _init_worker(episode_queue)
    run = train(RunConfig.from_dict(config_data), runs_dir, progress=False,
                on_episode=_send_note if episode_queue is not None else None, **kwargs)
    return {name: (run.path / name).read_bytes() for name in _RUN_FILES_BACK if (run.path / name).is_file()}


def _receive_run(run_dir: Path, files: Mapping[str, bytes]) -> None:
    """Write a finished run sent back by a Ray task, unless this machine already sees it finished
    (a shared file system, or the local Ray). Atomic per file, ``done.json`` last."""
    from ..files import atomic_path
    from .store import DONE_FILE

    if (run_dir / DONE_FILE).is_file():
        return
    run_dir.mkdir(parents=True, exist_ok=True)
    for name in _RUN_FILES_BACK:
        if name in files:
            with atomic_path(run_dir / name) as tmp:
                tmp.write_bytes(files[name])


class RayExecutor(Executor):
    """One Ray task per run, one CPU each, on a cluster (``address``, e.g. ``"auto"`` on a node of
    a cluster started with ``ray start``) or on a local Ray that it starts itself (``address=None``;
    ``num_cpus`` CPUs, default all). Ray is imported only here: not on the env and agent import path.

    A task whose worker dies (killed, out of memory, a lost node) is retried up to
    ``max_retries`` times and resumes from the run's last checkpoint; an error raised by the run
    itself (a bad config) is not retried. Run folders are written under ``runs_dir`` by the
    workers (a path every node can reach: a shared file system, or the local machine) and the
    finished files are also sent back to the driver, which writes them where it does not see them.
    """

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None, max_retries: int = 3):
        if num_cpus is not None and (isinstance(num_cpus, bool) or not isinstance(num_cpus, int) or num_cpus < 1):
            raise ValueError(f"num_cpus must be a positive integer or None, got {num_cpus!r}")
        self.address = address
        self.num_cpus = num_cpus
        self.max_retries = int(max_retries)

    def __repr__(self) -> str:
        return f"RayExecutor(address={self.address!r}, num_cpus={self.num_cpus!r})"

    def connect(self) -> Any:
        """Import Ray and connect to (or start) it; returns the ``ray`` module."""
        try:
            import ray
        except ImportError:
            raise ImportError(
                "the Ray backend needs ray: pip install 'ray==2.61.0' (pinned in environment.lock; "
                "`make setup` installs it)") from None
        if not ray.is_initialized():
            if self.address is None:
                ray.init(num_cpus=self.num_cpus, include_dashboard=False, log_to_driver=False,
                         configure_logging=False)
            else:
                try:
                    ray.init(address=self.address, log_to_driver=False, configure_logging=False)
                except ConnectionError as exc:
                    raise ConnectionError(
                        f"no Ray cluster at address {self.address!r} ({exc}); start one with "
                        "`ray start --head` (then the others with `ray start --address HEAD:6379`), "
                        "or leave the address out to start a local Ray") from None
        return ray

    def run(self, pending, runs_dir, kwargs, failures, bar, groups=None) -> None:
        # one CPU a task: the runs train alone (``groups`` is ignored)
        ray = self.connect()
        from ray.util.queue import Queue

        runs_dir = Path(runs_dir).resolve()
        episode_queue = Queue() if bar.enabled else None
        task = ray.remote(num_cpus=1, max_retries=self.max_retries, retry_exceptions=False)(_train_in_ray)
        refs = {task.remote(c.to_dict(), str(runs_dir), kwargs, episode_queue): h for h, c in pending.items()}
        waiting = list(refs)
        capacity = max(1, int(ray.cluster_resources().get("CPU", 1)))
        try:
            while waiting:
                done_now, waiting = ray.wait(waiting, num_returns=len(waiting), timeout=1.0)
                if episode_queue is not None:
                    for note in _drain_ray(episode_queue):
                        bar.episode(note, running=min(capacity, len(waiting) + len(done_now)))
                for ref in done_now:
                    h = refs[ref]
                    try:
                        _receive_run(runs_dir / h, ray.get(ref))
                    except Exception as exc:  # noqa: BLE001 - reported with its hash
                        failures[h] = _ray_cause(exc)
                    bar.run_done(h, failed=h in failures)
        except BaseException:
            # Interrupted: cancel the tasks (their runs resume from their checkpoints next time).
            for ref in waiting:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            raise
        finally:
            if episode_queue is not None:
                with contextlib.suppress(Exception):
                    episode_queue.shutdown()


def _drain_ray(episode_queue: Any) -> list[dict[str, Any]]:
    notes = []
    with contextlib.suppress(Exception):
        notes = episode_queue.get_nowait_batch(episode_queue.qsize())
    return notes


def _ray_cause(exc: BaseException) -> BaseException:
    """The run's own exception out of Ray's wrapper (RayTaskError), so that messages stay ours."""
    cause = getattr(exc, "cause", None)
    return cause if isinstance(cause, BaseException) else exc


#: The backends of :func:`make_executor`.
BACKENDS = ("local", "ray")


def make_executor(backend: str = "local", *, workers: int = 2, address: str | None = None) -> Executor:
    """The executor of a backend: ``local`` (``workers`` processes) or ``ray`` (``address``: a
    cluster, or None for a local Ray of ``workers`` CPUs)."""
    if backend == "local":
        if address is not None:
            raise ValueError("an address is for the ray backend: use backend='ray' (--backend ray)")
        return LocalExecutor(workers)
    if backend == "ray":
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be a positive integer, got {workers!r}")
        return RayExecutor(address=address, num_cpus=None if address is not None else workers)
    raise ValueError(f"unknown backend {backend!r}; choose one of: {', '.join(BACKENDS)}")


def stacking_enabled(stack: bool | None = None) -> bool:
    """``stack``, or when None the environment's ``ETNAPATROL_STACK`` (on unless 0/false/no/off)."""
    if stack is not None:
        return bool(stack)
    return os.environ.get("ETNAPATROL_STACK", "1").strip().lower() not in ("0", "false", "no", "off")


class _RunReporter:
    """The plan's bar, and ``on_run`` for each run as it finishes (train_many)."""

    def __init__(self, bar: PlanBar, on_run: Callable[[Run], Any] | None, runs_dir: Path,
                 configs: Mapping[str, RunConfig]) -> None:
        self.bar, self.on_run, self.runs_dir, self.configs = bar, on_run, runs_dir, configs
        self.enabled = bar.enabled

    def episode(self, note: Mapping[str, Any], running: int = 1) -> None:
        self.bar.episode(note, running)

    def run_done(self, run_hash: str, failed: bool = False) -> None:
        self.bar.run_done(run_hash, failed)
        if not failed:
            self.finished(run_hash)

    def finished(self, run_hash: str) -> None:
        if self.on_run is not None:
            self.on_run(Run(self.runs_dir / run_hash, self.configs[run_hash]))


def train_many(
    run_configs: Iterable[RunConfig | Mapping[str, Any]],
    runs_dir: str | os.PathLike = "runs",
    *,
    workers: int = 2,
    backend: str = "local",
    address: str | None = None,
    executor: Executor | None = None,
    progress: bool = True,
    resume: bool = True,
    checkpoint_every: int = 10,
    device: str | None = None,
    keep_checkpoint: bool = True,
    stack: bool | None = None,
    max_stack: int = DEFAULT_MAX_STACK,
    on_run: Callable[[Run], Any] | None = None,
) -> list[Run]:
    """Train independent runs; return their Runs in input order.

    The runs train on ``executor``, else on :func:`make_executor` ``(backend, workers=workers,
    address=address)``: ``backend="local"`` trains in ``workers`` spawned processes (one torch
    thread each; ``workers=1``: here, one after the other), ``backend="ray"`` one Ray task per run
    on the cluster at ``address`` or on a local Ray of ``workers`` CPUs. Every backend runs the same
    :func:`~etnapatrol.runs.training.train`: same hashes, same results.

    Finished runs are cache hits and start nothing; the same config given twice trains once. One
    bar stands for the whole plan: runs done, running and failed of runs planned (cached ones
    count as done), the time left, and the current run's hash, episode, filtered reward, kappa and
    steps/s. One failing run does not stop the others: when all are done, :class:`TrainManyError`
    names each failed run's hash and carries the finished Runs. ``keep_checkpoint=False`` removes
    each finished run's ``checkpoint.pt`` (see :func:`~etnapatrol.runs.training.train`).

    ``stack=True`` (the local backend): runs that differ only in their seed or in a sweep's scalar
    hyperparameters train together in one process, ``max_stack`` at most a stack and at most
    :func:`~etnapatrol.runs.stacking.memory_share` of replay memory
    (:func:`~etnapatrol.runs.stacking.train_stacked`: each run's folder and result are those of
    its solo run, bit for bit). ``stack=False``: every run alone. ``None`` (the default): on,
    unless the environment sets ``ETNAPATROL_STACK=0`` (so that ``etnapatrol reproduce`` and the
    notebooks it runs can be told without a flag of their own).

    ``on_run(run)`` is called in this process with each run's :class:`Run` as soon as it is
    finished (cached runs first), while the others train on: a caller can record or evaluate
    runs as they come instead of waiting for the whole plan.

    In a script, call it under ``if __name__ == "__main__":`` (spawned workers import the script).
    """
    configs = [apply_device(as_run_config(c), device) for c in run_configs]
    if executor is None:
        executor = make_executor(backend, workers=workers, address=address)
    runs_dir = Path(runs_dir)
    hashes = [c.run_hash() for c in configs]
    pending: dict[str, RunConfig] = {}
    for h, c in zip(hashes, configs):
        if not Run(runs_dir / h, c).is_done:
            pending.setdefault(h, c)
    planned = len(set(hashes))
    kwargs = {"resume": resume, "checkpoint_every": checkpoint_every, "keep_checkpoint": keep_checkpoint}
    failures: dict[str, BaseException] = {}
    bar = PlanBar(progress_enabled(progress) and bool(pending), planned, planned - len(pending))
    by_hash = dict(zip(hashes, configs))
    reporter = _RunReporter(bar, on_run, runs_dir, by_hash)
    for h in by_hash:
        if h not in pending:
            reporter.finished(h)
    groups = None
    if stacking_enabled(stack) and pending and isinstance(executor, LocalExecutor):
        concurrent = 1 if executor.workers == 1 else executor.workers
        groups = stack_groups(pending, max_stack, memory_limit=memory_share(concurrent))
    try:
        if pending:
            executor.run(pending, runs_dir, kwargs, failures, reporter, groups)
    finally:
        bar.close()
    runs: list[Run | None] = [
        None if h in failures else Run(runs_dir / h, c) for h, c in zip(hashes, configs)
    ]
    if failures:
        raise TrainManyError(failures, runs)
    return [r for r in runs if r is not None]
