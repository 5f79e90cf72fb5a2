"""Training one run: the loop around ``DQNAgent.learn`` with its CSV log, checkpoints and resume.

:func:`train` trains one :class:`~etnapatrol.runs.config.RunConfig` into ``runs/<hash>/`` (the run
store, :mod:`etnapatrol.runs.store`); asking for a finished run returns it without training (the
cache), and a run killed mid-way resumes from its last checkpoint to the result of an
uninterrupted run with the same seed. :func:`prepare` builds the env and agent of a config.
Many runs at once: :func:`etnapatrol.runs.executors.train_many`.

The jobs around it live in their own modules of :mod:`etnapatrol.runs`: budgets
(:mod:`~etnapatrol.runs.budgets`), run configs and hashes (:mod:`~etnapatrol.runs.config`), run
folders and the run list (:mod:`~etnapatrol.runs.store`), progress bars
(:mod:`~etnapatrol.runs.progress`) and executors (:mod:`~etnapatrol.runs.executors`).

Typical use::

    from etnapatrol.runs.config import RunConfig
    from etnapatrol.runs.training import train
    run = train(RunConfig.create(map="etna", preset="tuned", obs="rgb", budget="quick", seed=0))
    run.episodes["filtered_reward"]          # numpy array, one value per episode
    agent = run.load_agent("best")
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..files import atomic_path, torch_save_atomic, write_json_atomic
from .budgets import filter_step
from .config import RunConfig
from .configjson import jsonable
from .store import (
    AGENT_FILE, CHECKPOINT_FILE, CHECKPOINT_FORMAT, CONFIG_FILE, CheckpointError, DONE_FILE,
    EPISODES_FILE, EPISODE_COLUMNS, EVALUATIONS_FILE, RESTART_FIX, Run, format_value, git_commit,
    load_checkpoint, now, one_line, package_versions, read_episodes, recorded_map_folder, run_lock,
    truncate_episodes,
    write_episodes_header,
)
from .progress import episode_note, make_bar, progress_enabled

__all__ = ["EVAL_SEED", "apply_device", "as_run_config", "prepare", "train"]


#: Seed of the first held-out start of the periodic evaluations (keep_best="evaluation"): far
#: from the figures' evaluation seeds (0, 1, ...) and from any run seed's training starts.
EVAL_SEED = 1_000_003


class _EpisodeLog:
    """The learn() callback: CSV row, progress bar, periodic checkpoints."""

    def __init__(self, run_dir: Path, run_hash: str, rows: int, filtered: float | None,
                 wall_offset: float, checkpoint_every: int, bar: Any, n_envs: int = 1,
                 evaluator: "_KeepBestEvaluator | None" = None, total: int = 0, listener: Any = None):
        self.run_dir = run_dir
        self.run_hash = run_hash
        self.rows = rows
        self.filtered = filtered
        self.wall_offset = wall_offset
        self.checkpoint_every = checkpoint_every
        self.bar = bar
        self.start = time.perf_counter()
        self.file = open(run_dir / EPISODES_FILE, "a", newline="")
        self.last_checkpoint_rows = rows
        self.checkpoint_due = False
        self.n_envs = max(1, int(n_envs))
        self.evaluator = evaluator
        self.total = int(total)
        self.listener = listener

    def wall_time(self) -> float:
        return self.wall_offset + time.perf_counter() - self.start

    def __call__(self, agent: Any, record: Mapping[str, Any]) -> None:
        reward = float(record["reward"])
        self.filtered = filter_step(self.filtered, reward)
        self.rows += 1
        values = {
            **{k: record.get(k) for k in EPISODE_COLUMNS},
            "episode": int(agent.episode),
            "reward": reward,
            "filtered_reward": self.filtered,
            "env_steps": record.get("env_steps_total", record.get("env_steps")),
            "wall_time": self.wall_time(),
        }
        self.file.write(",".join(format_value(values[c]) for c in EPISODE_COLUMNS) + "\n")
        self.file.flush()
        if self.bar is not None:
            kappa = record.get("kappa")
            sps = record.get("sps")
            self.bar.set_postfix(
                {
                    "filtered reward": f"{self.filtered:.2f}",
                    "kappa": "-" if kappa is None else f"{float(kappa):.2f}",
                    "steps/s": "-" if sps is None else f"{float(sps):.0f}",
                },
                refresh=False,
            )
            self.bar.update(1)
        if self.listener is not None:
            self.listener(episode_note(self.run_hash, int(agent.episode), self.total, self.filtered, record))
        if self.evaluator is not None:
            self.evaluator(agent)
        if self.rows % self.checkpoint_every == 0:
            self.checkpoint_due = True
        # With a vector env, checkpoint only once every sub-env has ended its episode (they end
        # together: same battery, no goal state), so that no sub-episode is in flight.
        if self.checkpoint_due and int(agent.episode) % self.n_envs == 0:
            self.checkpoint(agent)

    def checkpoint(self, agent: Any) -> None:
        """agent.pt, then checkpoint.pt: a checkpoint never refers to missing weights."""
        _save_weights(agent, self.run_dir)
        state = {
            "format": CHECKPOINT_FORMAT,
            "run_hash": self.run_hash,
            "episode": int(agent.episode),
            "csv_rows": int(self.rows),
            "filtered_reward": float("nan") if self.filtered is None else float(self.filtered),
            "wall_time": float(self.wall_time()),
            "agent": agent.checkpoint_state(),
        }
        torch_save_atomic(state, self.run_dir / CHECKPOINT_FILE)
        self.last_checkpoint_rows = self.rows
        self.checkpoint_due = False

    def close(self) -> None:
        self.file.close()


class _KeepBestEvaluator:
    """keep_best="evaluation": every ``eval_every`` episodes, fly the greedy policy on
    ``eval_episodes`` held-out starts and keep its weights as "best" when its figure of merit is
    the best so far (SB3's EvalCallback). It uses its own env and seeds and touches no RNG of
    the agent's, so training is the same with or without it. Each evaluation is a row of
    ``evaluations.csv``."""

    def __init__(self, run_dir: Path, run_config: RunConfig, agent_config: Any, episode: int):
        from etnapatrol.problem.metrics import LOWER_IS_BETTER

        self.env = run_config.make_env()
        self.every = int(agent_config.eval_every)
        self.n_episodes = int(agent_config.eval_episodes)
        self.metric = agent_config.eval_metric
        self.sign = -1.0 if self.metric in LOWER_IS_BETTER else 1.0
        self.path = run_dir / EVALUATIONS_FILE
        if self.path.exists():  # resumed: drop the evaluations made after the checkpoint
            lines = self.path.read_text().splitlines(keepends=True)
            kept = lines[:1] + [ln for ln in lines[1:] if int(ln.split(",", 1)[0]) <= episode]
            self.path.write_text("".join(kept))

    def __call__(self, agent: Any) -> None:
        if int(agent.episode) % self.every:
            return
        from etnapatrol.measures.evaluation import evaluate_policy

        result = evaluate_policy(agent, self.env, n_episodes=self.n_episodes, seed=EVAL_SEED)
        if self.metric not in result.metrics:
            raise ValueError(f"eval_metric={self.metric!r} is not a metric of the evaluation; use "
                             f"one of {', '.join(sorted(result.metrics))}")
        value = float(np.mean(result.metrics[self.metric]))
        kept = agent.offer_best(self.sign * value)
        new = not self.path.exists()
        with open(self.path, "a") as f:
            if new:
                f.write("episode,metric,value,kappa,t_eff,kept\n")
            f.write(f"{int(agent.episode)},{self.metric},{value:.9g},{np.mean(result.metrics['kappa']):.9g},"
                    f"{np.mean(result.metrics['t_eff']):.9g},{int(kept)}\n")


def _save_weights(agent: Any, run_dir: Path) -> None:
    with atomic_path(run_dir / AGENT_FILE) as tmp:
        agent.save(tmp)


def apply_device(config: RunConfig, device: str | None) -> RunConfig:
    if device is None:
        return config
    names = {f.name for f in dataclasses.fields(config.agent)}
    if "device" not in names:
        raise ValueError(f"DQNConfig has no device field; cannot train on {device!r}")
    return config.replace(agent=dataclasses.replace(config.agent, device=device))


def as_run_config(config: RunConfig | Mapping[str, Any]) -> RunConfig:
    if isinstance(config, RunConfig):
        return config
    if isinstance(config, Mapping):
        return RunConfig.from_dict(config)
    raise TypeError(f"expected a RunConfig (or its to_dict()), got {config!r}")


def prepare(run_config: RunConfig, device: str | None = None) -> tuple[Any, Any]:
    """Build the run's env and agent, which validates both (raises before any training).

    Returns ``(env, agent)``. Raises ValueError (or the map module's error) for an impossible
    config: an unknown map or obs, a negative learning rate, a batch larger than the memory...
    """
    run_config = apply_device(as_run_config(run_config), device)
    agent_config = run_config.agent_config()
    validate = getattr(agent_config, "validate", None)
    if callable(validate):
        validate()
    env = run_config.make_training_env()
    from ..learning.agent import DQNAgent  # torch: imported by the commands that train

    agent = DQNAgent(env, agent_config, seed=run_config.seed)
    return env, agent


def train(
    run_config: RunConfig | Mapping[str, Any],
    runs_dir: str | os.PathLike = "runs",
    *,
    resume: bool = True,
    progress: bool = True,
    checkpoint_every: int = 10,
    device: str | None = None,
    force: bool = False,
    keep_checkpoint: bool = True,
    on_episode: Any = None,
) -> Run:
    """Train one run into ``runs_dir/<hash>/`` and return it; a finished run returns at once.

    Args:
        run_config: the run (:class:`RunConfig` or its ``to_dict()``).
        runs_dir: the folder holding the run folders.
        resume: continue a partial run from its ``checkpoint.pt`` (False: start it afresh).
            With ``num_envs=1`` the resumed run ends bit-identical to an uninterrupted one
            (timing columns aside); with a vector env it continues correctly but not
            bit-identically (the agent restarts the sub-envs on restore).
        progress: show a tqdm bar (episode, filtered reward, kappa, steps/s) in a terminal or
            notebook; see :func:`progress_enabled` and ``ETNAPATROL_PROGRESS``.
        checkpoint_every: write agent.pt and checkpoint.pt every this many episodes
            (and always at the end); with a vector env, at the next step where every sub-env
            has ended its episode.
        device: override the agent config's device (``cpu``, ``cuda``, ``auto``); part of the hash.
        force: retrain a finished run from scratch.
        keep_checkpoint: keep ``checkpoint.pt`` once the run is done (False: remove it; a
            finished run is a cache hit and never resumes, and the checkpoint is the largest
            file of the folder: the weights three times, Adam's two moments and the replay memory).
        on_episode: called after each logged episode with a dict (run, episode, episodes,
            filtered_reward, kappa, sps); :func:`train_many` draws its plan's bar with it.

    Raises:
        CheckpointError: the partial run's checkpoint, or a finished run's done.json or agent.pt,
            is unreadable (delete it, or ``--restart`` / ``resume=False``).
        RunLockedError: another process is training the same run.
        ValueError: an impossible config (raised before anything is written).
    """
    if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int) or checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be a positive integer, got {checkpoint_every!r}")
    run_config = apply_device(as_run_config(run_config), device)
    run_hash = run_config.run_hash()
    run_dir = Path(runs_dir) / run_hash
    run = Run(run_dir, run_config)
    if run.is_done and not force:
        _check_done(run, run_hash)
        return run

    env, agent = prepare(run_config)  # validates before the folder is touched
    try:
        _train_locked(run, run_config, agent, resume=resume, progress=progress,
                      checkpoint_every=checkpoint_every, force=force, keep_checkpoint=keep_checkpoint,
                      on_episode=on_episode)
    finally:
        _close_env(env)
    return run


def _train_locked(run: Run, run_config: RunConfig, agent: Any, **session: Any) -> None:
    with _run_session(run, run_config, agent, **session) as log:
        if log is not None:
            remaining = run_config.budget.episodes - int(agent.episode)
            if remaining > 0:
                agent.learn(remaining, callback=log)


@contextlib.contextmanager
def _run_session(run: Run, run_config: RunConfig, agent: Any, *, resume: bool, progress: bool,
                 checkpoint_every: int, force: bool, keep_checkpoint: bool = True,
                 on_episode: Any = None, stacked_with: tuple[str, ...] = ()) -> Iterator[Any]:
    """A run's folder while it trains: locked, started afresh or restored from its checkpoint
    into ``agent``; yields the learn callback (None when another process finished the run
    meanwhile). On a clean exit: the final checkpoint and ``done.json`` (naming the runs it was
    trained stacked with, if any: :mod:`etnapatrol.runs.stacking`)."""
    run_dir, run_hash = run.path, run.hash
    run_dir.mkdir(parents=True, exist_ok=True)
    with run_lock(run_dir):
        checkpoint_path = run_dir / CHECKPOINT_FILE
        if run.is_done and not force:  # finished by another process while we prepared
            yield None
            return
        if force or not resume or not checkpoint_path.exists():
            _start_fresh(run_dir, run_config, run_hash)
            rows, filtered, wall_offset = 0, None, 0.0
        else:
            _check_config_json(run, run_hash)
            state = load_checkpoint(checkpoint_path, run_hash)
            try:
                agent.restore_checkpoint(state["agent"])
            except Exception as exc:  # noqa: BLE001
                raise CheckpointError(
                    f"checkpoint {checkpoint_path} does not fit this run's agent ({one_line(exc)}); {RESTART_FIX}"
                ) from exc
            rows = int(state["csv_rows"])
            truncate_episodes(run_dir / EPISODES_FILE, rows)
            filtered = None if math.isnan(state["filtered_reward"]) else float(state["filtered_reward"])
            wall_offset = float(state.get("wall_time", 0.0))

        total = run_config.budget.episodes
        bar = make_bar(progress_enabled(progress), total, int(agent.episode), f"run {run_hash}")
        evaluator = (_KeepBestEvaluator(run_dir, run_config, agent.config, int(agent.episode))
                     if agent.config.keep_best == "evaluation" else None)
        log = _EpisodeLog(run_dir, run_hash, rows, filtered, wall_offset, checkpoint_every, bar,
                          n_envs=run_config.num_envs, evaluator=evaluator, total=total, listener=on_episode)
        try:
            yield log
            if log.last_checkpoint_rows != log.rows or not checkpoint_path.exists():
                log.checkpoint(agent)  # the final state (agent.pt too)
        finally:
            log.close()
            if bar is not None:
                bar.close()
        episodes = read_episodes(run_dir / EPISODES_FILE)
        write_json_atomic(
            run_dir / DONE_FILE,
            {
                "run_hash": run_hash,
                "episodes": int(agent.episode),
                "env_steps": int(episodes["env_steps"][-1]) if len(episodes["env_steps"]) else 0,
                "best_reward": float(np.nanmax(episodes["reward"])) if len(episodes["reward"]) else None,
                "final_filtered_reward": float(episodes["filtered_reward"][-1]) if len(episodes["reward"]) else None,
                "wall_time": log.wall_time(),
                "finished": now(),
                **({"stacked_with": list(stacked_with)} if stacked_with else {}),
            },
        )
        if not keep_checkpoint:
            with contextlib.suppress(FileNotFoundError):
                checkpoint_path.unlink()


def _close_env(env: Any) -> None:
    with contextlib.suppress(Exception):
        env.close()


def _check_done(run: Run, run_hash: str) -> None:
    """A finished run is returned from the cache only if its config.json, done.json and agent.pt
    are whole."""
    _check_config_json(run, run_hash)
    info = run.done_info or {}
    if info.get("run_hash") not in (None, run_hash):
        raise CheckpointError(
            f"{run.path / DONE_FILE} names run {info.get('run_hash')}, not {run_hash}; {RESTART_FIX}"
        )
    agent_path = run.path / AGENT_FILE
    problem = None
    if not agent_path.is_file():
        problem = "is missing"
    else:
        # torch.save writes a zip archive: a truncated or damaged one fails its CRC check here,
        # without unpickling anything.
        import zipfile

        try:
            with zipfile.ZipFile(agent_path) as archive:
                if archive.testzip() is not None:
                    problem = "is damaged (a CRC check fails)"
        except (OSError, zipfile.BadZipFile, EOFError) as exc:
            problem = f"is truncated or not a torch file ({one_line(exc)})"
    if problem:
        raise CheckpointError(f"run {run_hash} is finished but its weights {agent_path} {problem}; "
                              f"{RESTART_FIX.replace('delete it', 'delete the run folder')}")


def _check_config_json(run: Run, run_hash: str) -> None:
    """A run folder's config.json must be a whole JSON object naming this run: a truncated one
    (a crash, a bad copy) is refused, not reported as finished."""
    file = run.path / CONFIG_FILE
    try:
        info = json.loads(file.read_text())
    except FileNotFoundError:
        problem = "is missing"
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        problem = f"is unreadable or truncated ({one_line(exc)})"
    else:
        problem = None if isinstance(info, dict) and info.get("run_hash") in (None, run_hash) else (
            f"does not name run {run_hash}")
    if problem:
        raise CheckpointError(f"run {run_hash}: {file} {problem}; "
                              f"{RESTART_FIX.replace('delete it', 'delete the run folder')}")


def _start_fresh(run_dir: Path, run_config: RunConfig, run_hash: str) -> None:
    for name in (CHECKPOINT_FILE, DONE_FILE, EPISODES_FILE, AGENT_FILE, EVALUATIONS_FILE):
        with contextlib.suppress(FileNotFoundError):
            (run_dir / name).unlink()
    write_json_atomic(
        run_dir / CONFIG_FILE,
        {
            "run_hash": run_hash,
            "run": run_config.to_dict(),
            "description": run_config.describe(),
            "budget": run_config.budget_label(),
            "seed": run_config.seed,
            "agent_config_scaled": jsonable(dataclasses.asdict(run_config.agent_config()), "agent"),
            "env_kwargs": jsonable(run_config.env_kwargs(), "env"),
            "map_digest": run_config.hash_payload()["map_digest"],
            # beside the hashed config, not in it: the run's hash stays what it was
            "map_folder": recorded_map_folder(run_config.env.get("map", "etna")),
            "versions": package_versions(),
            "git": git_commit(),
            "created": now(),
        },
    )
    write_episodes_header(run_dir / EPISODES_FILE)
