"""The run store: run folders, their files, locks and provenance.

A run folder ``runs/<hash>/`` holds ``config.json`` (the config, versions, git commit),
``episodes.csv`` (:data:`EPISODE_COLUMNS`), ``evaluations.csv`` (periodic held-out evaluations),
``agent.pt`` (last and kept weights), ``checkpoint.pt`` (everything to resume exactly) and
``done.json`` (written last: a finished run is a cache hit). :class:`Run` reads one;
:func:`list_runs` lists them. Every file is written atomically (:mod:`etnapatrol.files`).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import platform
import subprocess
import sys
from collections.abc import Iterator, Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from ..files import atomic_path
from .config import RunConfig, map_label

__all__ = [
    "AGENT_FILE",
    "CHECKPOINT_FILE",
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "CONFIG_FILE",
    "DONE_FILE",
    "EPISODE_COLUMNS",
    "EPISODES_FILE",
    "EVALUATIONS_FILE",
    "format_runs_table",
    "format_value",
    "git_commit",
    "list_runs",
    "load_checkpoint",
    "LOCK_FILE",
    "MapChangedError",
    "now",
    "one_line",
    "package_versions",
    "read_episodes",
    "rows_without_timing",
    "recorded_map_folder",
    "RESTART_FIX",
    "Run",
    "run_lock",
    "is_locked",
    "RUN_TABLE_COLUMNS",
    "RunLockedError",
    "TIMING_COLUMNS",
    "truncate_episodes",
    "WEIGHTS",
    "write_episodes_header",
]


#: Columns of ``episodes.csv``, in order.
EPISODE_COLUMNS = (
    "episode",
    "reward",
    "filtered_reward",
    "loss",
    "epsilon",
    "kappa",
    "t_eff",
    "t_mean",
    "coverage",
    "illegal_moves",
    "steps",
    "env_steps",
    "wall_time",
    "sps",
)


_INT_COLUMNS = frozenset({"episode", "steps", "env_steps"})


#: Columns that measure the machine, not the learning: they differ between two identical runs.
TIMING_COLUMNS = ("wall_time", "sps")


CONFIG_FILE = "config.json"


EPISODES_FILE = "episodes.csv"


CHECKPOINT_FILE = "checkpoint.pt"


DONE_FILE = "done.json"


LOCK_FILE = ".lock"


AGENT_FILE = "agent.pt"


EVALUATIONS_FILE = "evaluations.csv"


WEIGHTS = ("best", "last")


CHECKPOINT_FORMAT = 1


#: The fix for a run folder whose files cannot be resumed from: the CLI's and the library's words.
RESTART_FIX = "delete it, or train from scratch with `etnapatrol train ... --restart` (train(..., resume=False))"


def one_line(exc: BaseException, limit: int = 160) -> str:
    """``Type: message`` of an exception on one line, cut to ``limit`` characters (torch's
    unpickling errors span many lines)."""
    text = " ".join(str(exc).split())
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return f"{type(exc).__name__}: {text}"


class CheckpointError(RuntimeError):
    """A run folder's checkpoint cannot be used to resume (unreadable, or not this run's)."""


class MapChangedError(ValueError):
    """The map on disk is no longer the one a run trained on (its digest differs)."""


class RunLockedError(RuntimeError):
    """Another process is training the same run (same hash) right now."""


def package_versions() -> dict[str, str | None]:
    from importlib import metadata

    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in ("etnapatrol", "numpy", "torch", "gymnasium"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            module = sys.modules.get(name)
            versions[name] = getattr(module, "__version__", None)
    return versions


def git_commit(where: str | os.PathLike | None = None) -> dict[str, Any] | None:
    """The commit of the repository holding ``where`` (default: this package) and whether its code
    is dirty; None outside a git checkout. Changes under ``results/`` (written by reproduce while
    it runs) do not count as dirty."""
    where = Path(where) if where is not None else Path(__file__).resolve().parent
    try:
        commit = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
        )
        if commit.returncode != 0:
            return None
        status = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no", "--", ":(top)",
             ":(top,exclude)results"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit.stdout.strip(), "dirty": bool(status.stdout.strip())}


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def format_value(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return str(int(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    value = float(value)
    if math.isnan(value):
        return ""
    return repr(value)  # shortest text that reads back to the same float


def read_episodes(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """``episodes.csv`` (a run folder or the file) as a dict column -> numpy array.

    Integer columns (episode, steps, env_steps) are int64, the others float64 (empty -> NaN).
    """
    path = Path(path)
    if path.is_dir():
        path = path / EPISODES_FILE
    if not path.exists():
        return {c: np.zeros(0, dtype=np.int64 if c in _INT_COLUMNS else np.float64) for c in EPISODE_COLUMNS}
    text = path.read_text()
    lines = text.split("\n")
    lines = [ln for ln in lines[:-1] if ln]  # the piece after the last newline is a line being written
    if not lines:
        raise ValueError(f"{path} has no header line; expected {','.join(EPISODE_COLUMNS)}")
    header = lines[0].split(",")
    rows = [ln.split(",") for ln in lines[1:]]
    rows = [r for r in rows if len(r) == len(header)]
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        cells = [r[j] for r in rows]
        if name in _INT_COLUMNS:
            out[name] = np.array([int(c) if c else -1 for c in cells], dtype=np.int64)
        else:
            out[name] = np.array([float(c) if c else np.nan for c in cells], dtype=np.float64)
    return out


def rows_without_timing(path: str | os.PathLike) -> list[list[str]]:
    """The rows of an ``episodes.csv`` (header first) without its timing columns: what one
    training learned, equal between two trainings of a config that learn the same."""
    path = Path(path)
    lines = path.read_text(encoding="utf-8").splitlines() if path.is_file() else []
    if not lines:
        return []
    keep = [j for j, name in enumerate(lines[0].split(",")) if name not in TIMING_COLUMNS]
    return [[row.split(",")[j] for j in keep] for row in lines]


def truncate_episodes(path: Path, n_rows: int) -> None:
    """Keep the header and the first ``n_rows`` rows of ``episodes.csv`` (atomically)."""
    if not path.exists():
        if n_rows == 0:
            write_episodes_header(path)
            return
        raise CheckpointError(
            f"{path} is missing but the checkpoint counts {n_rows} episodes; "
            f"{RESTART_FIX}"
        )
    lines = path.read_text().splitlines(keepends=True)
    kept = lines[: n_rows + 1]
    if len(kept) < n_rows + 1 or (kept and not kept[-1].endswith("\n")):
        raise CheckpointError(
            f"{path} has fewer complete rows than the {n_rows} episodes of its checkpoint; "
            f"{RESTART_FIX}"
        )
    with atomic_path(path) as tmp:
        tmp.write_text("".join(kept))


def write_episodes_header(path: Path) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(",".join(EPISODE_COLUMNS) + "\n")


class Run:
    """A run folder: its config, its per-episode log, its weights.

    Attributes:
        path: the run folder ``runs_dir/<hash>``.
        config: the :class:`RunConfig`.
    """

    def __init__(self, path: str | os.PathLike, config: RunConfig | None = None):
        self.path = Path(path)
        self.recorded_map_digest: str | None = None
        if config is None:
            info = _read_config_json(self.path)
            config = RunConfig.from_dict(info["run"])
            self.recorded_map_digest = info.get("map_digest")
            config = _with_recorded_map(config, info.get("map_folder"))
        self.config = config

    def check_map(self, allow_changed: bool = False) -> None:
        """Raise :class:`MapChangedError` when the run's map on disk no longer has the digest
        recorded when the run started (``allow_changed``: use it anyway)."""
        if self.recorded_map_digest is None or allow_changed:
            return
        now = self.config.hash_payload()["map_digest"]
        if now != self.recorded_map_digest:
            raise MapChangedError(
                f"run {self.hash}: its map {self.config.env.get('map', 'etna')} has changed since the run "
                f"trained (digest {self.recorded_map_digest}, now {now}); train again on it, or add "
                f"--map-changed ok to use the changed map anyway")

    @classmethod
    def open(cls, run: str | os.PathLike, runs_dir: str | os.PathLike = "runs") -> Run:
        """A run from its folder, or from its hash (or a unique prefix of it) under ``runs_dir``."""
        path = Path(run)
        if (path / CONFIG_FILE).exists():
            return cls(path)
        runs_dir = Path(runs_dir)
        if runs_dir.is_dir():
            matches = sorted(p for p in runs_dir.iterdir() if p.name.startswith(str(run)) and (p / CONFIG_FILE).exists())
            if len(matches) == 1:
                return cls(matches[0])
            if len(matches) > 1:
                names = ", ".join(p.name for p in matches)
                raise ValueError(f"run {str(run)!r} is ambiguous under {runs_dir}: {names}; give more of the hash")
        raise FileNotFoundError(
            f"no run {str(run)!r}: expected a run folder holding {CONFIG_FILE}, or a run hash under "
            f"{runs_dir} (see `etnapatrol runs list --dir {runs_dir}`)"
        )

    @property
    def hash(self) -> str:
        """The run's hash (its folder name)."""
        return self.path.name

    @property
    def is_done(self) -> bool:
        """Whether the run has finished (``done.json`` exists)."""
        return (self.path / DONE_FILE).exists()

    @property
    def status(self) -> str:
        """``done``, ``partial`` (started, resumable) or ``new`` (nothing trained yet)."""
        if self.is_done:
            return "done"
        if (self.path / CHECKPOINT_FILE).exists() or (self.path / EPISODES_FILE).exists():
            return "partial"
        return "new"

    @property
    def info(self) -> dict[str, Any]:
        """``config.json`` as a dict (versions, commit, creation time, the run config)."""
        return _read_config_json(self.path)

    @property
    def done_info(self) -> dict[str, Any] | None:
        """``done.json`` as a dict (None while the run is not finished)."""
        path = self.path / DONE_FILE
        if not path.exists():
            return None
        try:
            info = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CheckpointError(f"{path} is unreadable or truncated ({one_line(exc)}); "
                                  f"{RESTART_FIX}") from None
        if not isinstance(info, dict):
            raise CheckpointError(f"{path} holds {type(info).__name__}, not a JSON object; {RESTART_FIX}")
        return info

    @property
    def episodes(self) -> dict[str, np.ndarray]:
        """``episodes.csv`` as a dict column -> numpy array (:data:`EPISODE_COLUMNS`)."""
        return read_episodes(self.path / EPISODES_FILE)

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of the run's ``PatrolEnv`` (with ``max_steps``)."""
        return self.config.env_kwargs()

    def make_env(self, **overrides: Any) -> Any:
        """A ``PatrolEnv`` like the one the run trained on (``overrides`` change some parameters)."""
        return self.config.make_env(**overrides)

    @property
    def agent_path(self) -> Path:
        """``agent.pt``: the saved agent (last and best-episode weights)."""
        return self.path / AGENT_FILE

    def load_agent(self, which: str = "best", env: Any = None, **config_overrides: Any) -> Any:
        """The trained agent acting with its ``best`` (best-episode reward, the thesis') or ``last`` weights.

        ``env`` defaults to :meth:`make_env`; ``config_overrides`` change compute fields (device, bf16).
        """
        if which not in WEIGHTS:
            raise ValueError(f"which must be one of {', '.join(WEIGHTS)}, got {which!r}")
        path = self.agent_path
        if not path.exists():
            raise FileNotFoundError(
                f"{path} does not exist: run {self.hash} has saved no weights yet (status {self.status}); "
                "train it first"
            )
        from ..learning.agent import DQNAgent

        return DQNAgent.load(
            path, env=env if env is not None else self.make_env(), weights=which, **config_overrides
        )

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r}, {self.config.describe()}, status={self.status})"


def recorded_map_folder(map_value: Any) -> str | None:
    """The absolute folder of a run's map, kept in config.json beside the hashed config (so the
    run's hash does not change) and used when the map's name does not resolve from the working folder."""
    if not isinstance(map_value, (str, os.PathLike)):
        return None
    from ..problem.maps import load_map

    folder = load_map(map_value).folder
    return None if folder is None else str(Path(folder).resolve())


def _with_recorded_map(config: RunConfig, folder: str | None) -> RunConfig:
    from ..problem.maps import maps_dir

    value = config.env.get("map", "etna")
    if not folder or not isinstance(value, str) or Path(value).is_dir() or (maps_dir() / value).is_dir():
        return config
    if Path(folder).name != Path(value).name:  # the hash names the map by its folder's name
        return config
    return config.replace(env={**config.env, "map": folder})


def _read_config_json(path: Path) -> dict[str, Any]:
    file = Path(path) / CONFIG_FILE
    try:
        return json.loads(file.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{file} does not exist: {path} is not a run folder") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{file} is not valid JSON ({exc}); delete the run folder to retrain it") from None


@contextlib.contextmanager
def run_lock(run_dir: Path) -> Iterator[None]:
    """An exclusive lock on the run folder (released by the OS if the process dies)."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    with open(run_dir / LOCK_FILE, "a+") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunLockedError(
                f"run {run_dir.name} is being trained by another process (lock {run_dir / LOCK_FILE}); "
                "wait for it to finish"
            ) from None
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def is_locked(run_dir: str | os.PathLike) -> bool:
    """Whether another process holds ``run_dir``'s lock (:func:`run_lock`): it is training that run
    now. False for a folder that does not exist or has never been locked, and off POSIX."""
    try:
        import fcntl
    except ImportError:
        return False
    lock = Path(run_dir) / LOCK_FILE
    if not lock.is_file():
        return False
    with open(lock, "a+") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        return False


def load_checkpoint(path: str | os.PathLike, run_hash: str | None = None) -> dict[str, Any]:
    """Read a ``checkpoint.pt`` (``weights_only=True``); :class:`CheckpointError` if unusable."""
    import torch

    path = Path(path)
    fix = RESTART_FIX
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user problem
        raise CheckpointError(f"checkpoint {path} is corrupt or unreadable ({one_line(exc)}); {fix}") from exc
    if not isinstance(state, dict) or not {"format", "episode", "csv_rows", "agent"} <= set(state):
        raise CheckpointError(f"checkpoint {path} is not an etnapatrol training checkpoint; {fix}")
    if state["format"] != CHECKPOINT_FORMAT:
        raise CheckpointError(f"checkpoint {path} has format {state['format']}, expected {CHECKPOINT_FORMAT}; {fix}")
    if run_hash is not None and state.get("run_hash") != run_hash:
        raise CheckpointError(f"checkpoint {path} belongs to run {state.get('run_hash')}, not {run_hash}; {fix}")
    return state


RUN_TABLE_COLUMNS = (
    "hash", "map", "preset", "obs", "relevance", "budget", "seed", "episodes", "status", "best_reward",
)


def list_runs(runs_dir: str | os.PathLike = "runs") -> list[dict[str, Any]]:
    """One row per run folder under ``runs_dir``, oldest first.

    Row keys: hash, map, preset, obs, relevance, budget, seed, episodes_done, episodes_total,
    status (``done`` / ``partial`` / ``new``), best_reward (NaN before the first episode), path.
    Folders without a readable ``config.json`` are listed with status ``invalid``.
    """
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        return []
    rows = []
    for folder in sorted(p for p in runs_dir.iterdir() if p.is_dir()):
        if not (folder / CONFIG_FILE).exists():
            continue
        try:
            info = _read_config_json(folder)
            data = info["run"]
            run = Run(folder, RunConfig.from_dict(data))
        except Exception as exc:  # noqa: BLE001 - a broken folder must not hide the others
            rows.append({"hash": folder.name, "status": "invalid", "error": str(exc), "path": str(folder),
                         "created": ""})
            continue
        config = run.config
        episodes = run.episodes
        rewards = episodes["reward"]
        rows.append(
            {
                "hash": folder.name,
                "map": map_label(config.env.get("map")),
                "preset": config.preset,
                "obs": config.env.get("obs", ""),
                "relevance": config.env.get("relevance", ""),
                "budget": config.budget.name,
                "seed": config.seed,
                "episodes_done": int(len(rewards)),
                "episodes_total": config.budget.episodes,
                "status": run.status,
                "best_reward": float(np.nanmax(rewards)) if len(rewards) and not np.all(np.isnan(rewards)) else float("nan"),
                "path": str(folder),
                "created": info.get("created", ""),
            }
        )
    rows.sort(key=lambda r: (r.get("created") or "", r["hash"]))
    return rows


def format_runs_table(rows: list[Mapping[str, Any]]) -> str:
    """``list_runs`` rows as an aligned text table."""
    header = list(RUN_TABLE_COLUMNS)
    table = [header]
    for r in rows:
        if r.get("status") == "invalid":
            table.append([r["hash"], "-", "-", "-", "-", "-", "-", "-", "invalid", "-"])
            continue
        best = r["best_reward"]
        table.append(
            [
                r["hash"], r["map"], r["preset"], str(r["obs"]), str(r["relevance"]), r["budget"], str(r["seed"]),
                f"{r['episodes_done']}/{r['episodes_total']}", r["status"],
                "-" if best != best else f"{best:.2f}",
            ]
        )
    widths = [max(len(row[j]) for row in table) for j in range(len(header))]
    buf = io.StringIO()
    for row in table:
        buf.write("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() + "\n")
    return buf.getvalue()
