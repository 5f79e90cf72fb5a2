"""Training runs: budgets, run folders, per-episode CSV, atomic checkpoints, resume, cache.

A training run is data. :class:`RunConfig` holds everything that determines its result (the
environment's keyword arguments, the agent's :class:`~etnapatrol.agent.DQNConfig`, the
:class:`Budget`, the seed and the number of parallel environments); its :meth:`RunConfig.run_hash`
names the run folder, so asking :func:`train` for a finished run returns it without training
(the cache), and a run killed mid-way resumes from its last checkpoint to exactly the result of an
uninterrupted run with the same seed.

A run folder ``runs/<hash>/`` holds:

``config.json``
    the full run config, the budget, the seed, package versions, the git commit, the creation time.
``episodes.csv``
    one row per training episode (:data:`EPISODE_COLUMNS`), including the thesis' filtered reward
    (factor 0.95, :func:`filter_rewards`).
``agent.pt``
    the agent (``DQNAgent.save``): its last weights and the weights of the episode with the best
    reward (the thesis keeps those); :meth:`Run.load_agent` picks either.
``checkpoint.pt``
    everything needed to resume exactly (weights, optimiser, replay memory, every RNG state,
    episode, CSV row count), rewritten atomically every few episodes and at the end.
``done.json``
    written last, when the run has finished; its presence makes the run a cache hit.

Typical use::

    from etnapatrol.training import RunConfig, train
    run = train(RunConfig.create(map="etna", preset="tuned", obs="rgb", budget="quick", seed=0))
    run.episodes["filtered_reward"]          # numpy array, one value per episode
    agent = run.load_agent("best")
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator, Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "BUDGETS",
    "Budget",
    "CheckpointError",
    "EPISODE_COLUMNS",
    "REFERENCE_EPISODES",
    "REWARD_FILTER_FACTOR",
    "Run",
    "RunConfig",
    "RunLockedError",
    "TrainManyError",
    "filter_rewards",
    "format_runs_table",
    "TIMING_COLUMNS",
    "get_budget",
    "infer_preset",
    "list_runs",
    "load_checkpoint",
    "prepare",
    "progress_enabled",
    "read_episodes",
    "scale_agent_config",
    "PRESET_RUN",
    "preset_env",
    "EVAL_SEED",
    "train",
    "train_many",
]

#: Episodes of the thesis' training (Table 4.2): budgets scale epsilon-decay against it.
REFERENCE_EPISODES = 1500

#: The thesis' exponential reward filter: ``f = 0.95 f + 0.05 r``, starting at the first reward.
REWARD_FILTER_FACTOR = 0.95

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
#: Seed of the first held-out start of the periodic evaluations (keep_best="evaluation"): far
#: from the figures' evaluation seeds (0, 1, ...) and from any run seed's training starts.
EVAL_SEED = 1_000_003
WEIGHTS = ("best", "last")
_CHECKPOINT_FORMAT = 1
_HASH_LENGTH = 12
#: Agent fields added after runs were first cached, with their defaults: they enter a run's hash
#: only when set to something else, so that every run cached before them keeps its hash. Both
#: choose *how* the gradient step is computed (the same update to float32 rounding).
_HASH_NEUTRAL_DEFAULTS = {"fused_update": True, "target_cache": True, "keep_best": "reward",
                          "eval_every": 10, "eval_episodes": 8, "eval_metric": "weighted_idleness",
                          "budget_overrides": True, "augment": "none",
                          "bootstrap_truncation": True}


#: The fix for a run folder whose files cannot be resumed from: the CLI's and the library's words.
_RESTART_FIX = "delete it, or train from scratch with `etnapatrol train ... --restart` (train(..., resume=False))"


def _one_line(exc: BaseException, limit: int = 160) -> str:
    """``Type: message`` of an exception on one line, cut to ``limit`` characters (torch's
    unpickling errors span many lines)."""
    text = " ".join(str(exc).split())
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return f"{type(exc).__name__}: {text}"


class CheckpointError(RuntimeError):
    """A run folder's checkpoint cannot be used to resume (unreadable, or not this run's)."""


class RunLockedError(RuntimeError):
    """Another process is training the same run (same hash) right now."""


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


# --------------------------------------------------------------------------------------------
# Budgets (SPEC §5)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Budget:
    """How long a run trains (SPEC §5).

    Attributes:
        name: the budget's name, recorded with the run (``thesis``, ``quick``, ``smoke`` or custom).
        episodes: number of training episodes (thesis Table 4.2: 1500).
        max_steps: moves per episode, the UAV's battery (thesis Table 4.2: 300).
        agent_overrides: DQNConfig fields this budget sets on every run, as sorted (name, value)
            pairs (a dict is accepted), applied after the scaling of :func:`scale_agent_config`;
            e.g. ``{"bf16": True}`` or ``{"replay_ratio": 0.25}`` to make a CPU budget cheaper.
            Empty for the named budgets: they run the thesis' algorithm unchanged.
    """

    name: str
    episodes: int
    max_steps: int
    agent_overrides: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Budget name must be a non-empty string, got {self.name!r}")
        for attr in ("episodes", "max_steps"):
            value = getattr(self, attr)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"Budget {attr} must be a positive integer, got {value!r}")
            object.__setattr__(self, attr, int(value))
        overrides = self.agent_overrides
        pairs = overrides.items() if isinstance(overrides, Mapping) else overrides
        try:
            pairs = tuple(sorted((str(k), _jsonable(v, f"Budget.agent_overrides[{k}]")) for k, v in pairs))
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"Budget agent_overrides must map DQNConfig field names to values, got {overrides!r} ({exc})"
            ) from None
        object.__setattr__(self, "agent_overrides", pairs)

    @property
    def scale(self) -> float:
        """This budget's episodes over the thesis' 1500."""
        return self.episodes / REFERENCE_EPISODES

    def scaled_decay(self, decay: float) -> float:
        """Epsilon-decay per episode for this budget: ``decay * 1500 / episodes``.

        Epsilon decays linearly per episode (Table 4.2: 7e-4 from 1 to 0.01); scaling the decay
        with the episodes makes epsilon reach its floor at the same fraction of training.
        """
        return float(decay) * REFERENCE_EPISODES / self.episodes

    def scaled_interval(self, interval_episodes: int) -> int:
        """A period in episodes (the hard target copy every C episodes) at this budget's scale.

        Keeps the number of target copies per training (thesis: 1500 / 100 = 15), at least 1.
        """
        return max(1, round(int(interval_episodes) * self.scale))

    def __str__(self) -> str:
        extra = ", ".join(f"{k}={v!r}" for k, v in self.agent_overrides)
        return f"{self.name} ({self.episodes} episodes x {self.max_steps} moves{', ' + extra if extra else ''})"




def get_budget(budget: str | Budget | Mapping[str, Any]) -> Budget:
    """The :class:`Budget` named ``budget`` (or ``budget`` itself, or one built from a dict)."""
    if isinstance(budget, Budget):
        return budget
    if isinstance(budget, Mapping):
        return Budget(**budget)
    if isinstance(budget, str) and budget in BUDGETS:
        return BUDGETS[budget]
    known = ", ".join(str(b) for b in BUDGETS.values())
    raise ValueError(
        f"unknown budget {budget!r}; known budgets: {known}; "
        "or pass Budget(name, episodes, max_steps)"
    )


# --------------------------------------------------------------------------------------------
# Reward filter
# --------------------------------------------------------------------------------------------


def filter_rewards(rewards: Iterable[float], factor: float = REWARD_FILTER_FACTOR) -> np.ndarray:
    """The thesis' filtered episode reward: ``f_0 = r_0``, ``f_k = factor f_(k-1) + (1-factor) r_k``.

    This is the learning curve of the thesis' figures (its training loop, factor 0.95).
    """
    out = []
    filtered = None
    for r in rewards:
        filtered = _filter_step(filtered, float(r), factor)
        out.append(filtered)
    return np.asarray(out, dtype=np.float64)


def _filter_step(filtered: float | None, reward: float, factor: float = REWARD_FILTER_FACTOR) -> float:
    if filtered is None:
        return reward
    return factor * filtered + (1.0 - factor) * reward


# --------------------------------------------------------------------------------------------
# Run config
# --------------------------------------------------------------------------------------------


def _agent_module():
    from etnapatrol import agent

    return agent


def _agent_config_class():
    return _agent_module().DQNConfig


_MAP_TAG = "__patrol_map__"


def _is_patrol_map(obj: Any) -> bool:
    return all(hasattr(obj, a) for a in ("grid", "interest", "takeoff")) and not isinstance(obj, (str, os.PathLike))


def _map_to_json(patrol_map: Any) -> dict[str, Any]:
    """An in-memory map (``PatrolMap.from_arrays``) as plain JSON data, to store and hash it."""
    data = {
        "name": str(getattr(patrol_map, "name", "custom")),
        "grid": np.asarray(patrol_map.grid, dtype=np.int64).tolist(),
        "interest": np.asarray(patrol_map.interest, dtype=np.float64).tolist(),
        "takeoff": [int(x) for x in patrol_map.takeoff] if patrol_map.takeoff is not None else None,
    }
    transit = getattr(patrol_map, "transit", None)
    if transit is not None and np.asarray(transit).any():
        data["transit"] = np.asarray(transit, dtype=np.int64).tolist()
    if getattr(patrol_map, "cell_size_m", None) is not None:
        data["cell_size_m"] = float(patrol_map.cell_size_m)
    return {_MAP_TAG: data}


def _map_from_json(data: Mapping[str, Any]) -> Any:
    from etnapatrol.maps import PatrolMap

    d = data[_MAP_TAG]
    takeoff = tuple(d["takeoff"]) if d.get("takeoff") is not None else None
    extra: dict[str, Any] = {}
    if "transit" in d:
        extra["transit"] = np.asarray(d["transit"], dtype=bool)
    if "cell_size_m" in d:
        extra["cell_size_m"] = float(d["cell_size_m"])
    return PatrolMap.from_arrays(
        np.asarray(d["grid"], dtype=bool),
        interest=np.asarray(d["interest"], dtype=np.float64),
        name=d["name"],
        takeoff=takeoff,
        **extra,
    )


def _jsonable(value: Any, where: str) -> Any:
    """``value`` as canonical JSON data (tuples -> lists, numpy scalars -> python)."""
    if _is_patrol_map(value):
        return _map_to_json(value)
    if isinstance(value, (str, bool)) or value is None:
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        if not math.isfinite(float(value)):
            raise ValueError(f"{where} must be a finite number, got {value!r}")
        return float(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, where) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v, f"{where}.{k}") for k, v in value.items()}
    raise TypeError(
        f"{where} = {value!r} cannot be stored in a run config (JSON); "
        "use numbers, strings, lists or a PatrolMap"
    )


#: The named budgets. ``thesis`` is Table 4.2, faithful (fp32, one gradient step per move).
#: ``quick`` must fit the whole study (28 runs, most at the nominal batch of 256, one with the x2
#: network) in under 45 minutes on 2 cores with 2 workers. Measured here, one worker thread: a
#: gradient step of the nominal network at batch 256 costs ~28 ms even in bf16, so at one step
#: per move the study would take ~110 minutes at only 60 episodes. ``quick`` therefore trains 80
#: episodes of 300 moves (epsilon reaching its floor at the same fraction of training) with one
#: gradient step every 5 moves (``replay_ratio=0.2``: 4,800 steps a run) and bf16 products: a
#: deliberate departure from SPEC §4 for speed, recorded in every run's config and hash. A
#: fresh-clone ``make reproduce`` took 39 minutes with it (53 at ``replay_ratio=0.25``, a timing
#: that shared the cores with another run), and 25 to 28 minutes since the fused step and the
#: target cache (commits 638f3be, 6da707e). ``smoke`` checks the plumbing in seconds: its 120
#: moves cannot fill the nominal batch of 256, so it trains at batch 16 (``SMOKE_BATCH_SIZE``:
#: learning starts at move 16, then one gradient step per move, 105 steps a run) so that the
#: shortest run is a trained network and DQN and DDQN differ (its ``batch_size`` override replaces
#: every experiment's own, so notebook 04's batch sweep is one run at ``smoke``).
SMOKE_BATCH_SIZE = 16
BUDGETS: dict[str, Budget] = {
    "thesis": Budget("thesis", episodes=1500, max_steps=300),
    "quick": Budget("quick", episodes=80, max_steps=300, agent_overrides={"bf16": True, "replay_ratio": 0.2}),
    "smoke": Budget("smoke", episodes=4, max_steps=30, agent_overrides={"batch_size": SMOKE_BATCH_SIZE}),
}


def _field_types(cls: type) -> dict[str, Any]:
    import typing

    try:
        return typing.get_type_hints(cls)
    except Exception:  # unresolved forward references: fall back to the raw annotations
        return {f.name: f.type for f in dataclasses.fields(cls)}


def _is_tuple_type(tp: Any) -> bool:
    import typing

    if tp is tuple:
        return True
    origin = typing.get_origin(tp)
    if origin is tuple:
        return True
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return any(_is_tuple_type(a) for a in typing.get_args(tp))
    return isinstance(tp, str) and tp.replace(" ", "").startswith(("tuple", "Tuple"))


def _agent_config_from_dict(data: Mapping[str, Any]) -> Any:
    """A DQNConfig from its ``asdict`` (JSON lists back to tuples where the field is a tuple)."""
    cls = _agent_config_class()
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(
            f"agent config has unknown fields {unknown}; DQNConfig fields are {sorted(names)}"
        )
    types = _field_types(cls)
    kwargs = {}
    for k, v in data.items():
        if isinstance(v, list) and _is_tuple_type(types.get(k)):
            v = tuple(v)
        kwargs[k] = v
    return cls(**kwargs)


@dataclass(frozen=True)
class RunConfig:
    """Everything that determines a training run's result; its hash names the run folder.

    Attributes:
        env: keyword arguments of :class:`~etnapatrol.env.PatrolEnv` (``map``, ``relevance``,
            ``obs``, ``start`` and any SPEC environment parameter), except ``max_steps``, which
            the budget sets. ``map`` is a map name, a map folder or a ``PatrolMap``.
        agent: the agent's :class:`~etnapatrol.agent.DQNConfig` at the thesis' scale (epsilon-decay
            per episode as for 1500 episodes); :meth:`agent_config` scales it to the budget. A dict
            (its ``asdict``) is accepted.
        budget: a :class:`Budget` or a budget name (``thesis``, ``quick``, ``smoke``).
        seed: the run's seed (network init, exploration, replay sampling, random starts).
        num_envs: parallel environments collecting experience (1: the thesis' single UAV).
    """

    env: Mapping[str, Any]
    agent: Any
    budget: Budget = field(default_factory=lambda: BUDGETS["quick"])
    seed: int = 0
    num_envs: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.env, Mapping):
            raise TypeError(f"RunConfig.env must be a dict of PatrolEnv keyword arguments, got {self.env!r}")
        env = dict(self.env)
        if "max_steps" in env:
            raise ValueError(
                "RunConfig.env must not set max_steps: the budget sets the moves per episode; "
                "pass Budget(name, episodes, max_steps) instead"
            )
        _jsonable(env, "RunConfig.env")  # fail now, not when the run is written
        object.__setattr__(self, "env", env)
        agent = self.agent
        cls = _agent_config_class()
        if isinstance(agent, str):
            agent = cls.preset(agent)
        elif isinstance(agent, Mapping):
            agent = _agent_config_from_dict(agent)
        elif not isinstance(agent, cls):
            raise TypeError(f"RunConfig.agent must be a DQNConfig, a dict or a preset name, got {agent!r}")
        object.__setattr__(self, "agent", agent)
        object.__setattr__(self, "budget", get_budget(self.budget))
        scale_agent_config(agent, self.budget)  # unknown budget overrides fail here
        for attr, low in (("seed", 0), ("num_envs", 1)):
            value = getattr(self, attr)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"RunConfig.{attr} must be an integer >= {low}, got {value!r}")
            object.__setattr__(self, attr, int(value))

    @classmethod
    def create(
        cls,
        map: Any = "etna",  # noqa: A002 - the env's own keyword
        preset: str = "ddqn",
        obs: str | None = None,
        relevance: str = "interest",
        budget: str | Budget = "quick",
        seed: int = 0,
        num_envs: int | None = None,
        agent: Mapping[str, Any] | None = None,
        env_preset: str | None = None,
        **env_params: Any,
    ) -> RunConfig:
        """A run config from a preset: ``agent`` overrides DQNConfig fields, ``env_params`` the env's,
        ``env_preset`` the environment's own preset (``"ancestor"``; ``PatrolEnv(preset=...)``).

        The preset's own environment settings and parallel envs (:data:`PRESET_RUN`) come first;
        ``obs``, ``num_envs`` and ``env_params`` given here win (``obs`` defaults to ``"rgb"``).

        Example: ``RunConfig.create(map="etna", preset="tuned", budget="thesis", recovery_rate=0.1)``.
        """
        agent_config = _agent_config_class().preset(preset, **dict(agent or {}))
        env = {"map": map, "relevance": relevance, "obs": "rgb", **preset_env(preset), **env_params}
        if env_preset is not None:
            env["preset"] = env_preset
        if obs is not None:
            env["obs"] = obs
        if num_envs is None:
            num_envs = int(PRESET_RUN.get(preset, {}).get("num_envs", 1))
        return cls(env=env, agent=agent_config, budget=budget, seed=seed, num_envs=num_envs)

    def replace(self, **changes: Any) -> RunConfig:
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    # -- what the run builds ---------------------------------------------------------------

    def env_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of ``PatrolEnv`` for this run (``max_steps`` from the budget)."""
        return {**self.env, "max_steps": self.budget.max_steps}

    def agent_config(self) -> Any:
        """The DQNConfig scaled to the budget (:func:`scale_agent_config`)."""
        return scale_agent_config(self.agent, self.budget)

    def make_env(self, **overrides: Any) -> Any:
        """One ``PatrolEnv`` with this run's parameters (``overrides`` change some)."""
        from etnapatrol.env import PatrolEnv

        return PatrolEnv(**{**self.env_kwargs(), **overrides})

    def make_training_env(self) -> Any:
        """The env the agent trains on: a ``PatrolEnv``, or a ``PatrolVectorEnv`` for num_envs > 1."""
        if self.num_envs == 1:
            return self.make_env()
        from etnapatrol.env import PatrolVectorEnv

        return PatrolVectorEnv(num_envs=self.num_envs, **self.env_kwargs())

    # -- serialisation and hash -----------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data; ``RunConfig.from_dict(c.to_dict()) == c``."""
        return {
            "env": _jsonable(self.env, "RunConfig.env"),
            "agent": _jsonable(dataclasses.asdict(self.agent), "RunConfig.agent"),
            "budget": dataclasses.asdict(self.budget),
            "seed": self.seed,
            "num_envs": self.num_envs,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RunConfig:
        """The inverse of :meth:`to_dict` (also reads ``config.json``'s ``run`` entry)."""
        missing = {"env", "agent", "budget"} - set(data)
        if missing:
            raise ValueError(f"run config data lacks {sorted(missing)}: {dict(data)!r}")
        env = {
            k: (_map_from_json(v) if isinstance(v, Mapping) and _MAP_TAG in v else v)
            for k, v in data["env"].items()
        }
        return cls(
            env=env,
            agent=dict(data["agent"]),
            budget=get_budget(data["budget"]),
            seed=data.get("seed", 0),
            num_envs=data.get("num_envs", 1),
        )

    def hash_payload(self) -> dict[str, Any]:
        """What the hash covers: the config, plus a digest of the map's cells and interest.

        A map is named by its folder; its digest makes a changed map file a new run. Agent fields
        of ``_HASH_NEUTRAL_DEFAULTS`` at their default are left out (older runs keep their hash).
        """
        payload = self.to_dict()
        for name, default in _HASH_NEUTRAL_DEFAULTS.items():
            if payload["agent"].get(name, default) == default:
                payload["agent"].pop(name, None)
        payload["map_digest"] = _map_digest(self.env.get("map", "etna"))
        return payload

    def run_hash(self) -> str:
        """Short sha256 of the canonical JSON (sorted keys) of :meth:`hash_payload`."""
        text = json.dumps(self.hash_payload(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode()).hexdigest()[:_HASH_LENGTH]

    def describe(self) -> str:
        """One line for messages: map, preset, obs, relevance, budget, seed."""
        return (
            f"map={_map_label(self.env.get('map'))} preset={infer_preset(self.agent)} "
            f"obs={self.env.get('obs', '?')} relevance={self.env.get('relevance', '?')} "
            f"budget={self.budget.name} seed={self.seed}"
        )


#: What a preset sets beyond its DQNConfig: environment parameters and parallel envs. The
#: appendix code ran the ancestor's environment, whose reward scale ([-6, 5], illegal -10) its
#: reported rewards (Fig. 5.15: about 700) need; the patrol agent reads the drone-centred view,
#: learns from the relevance each move collects (an empty cell costs r_min = -0.5, so that a loop
#: over just-visited cells is paid for: with r_min = 0 the greedy policy looped on 40% of its
#: moves), and collects with 8 envs.
PRESET_RUN: dict[str, dict[str, Any]] = {
    "appendix": {"env": {"preset": "ancestor"}},
    "appendix-tuned": {"env": {"preset": "ancestor"}},
    "patrol": {"env": {"obs": "ego", "reward": "relevance", "r_min": -0.5}, "num_envs": 8},
}


def preset_env(preset: str) -> dict[str, Any]:
    """The environment parameters that come with an agent preset (empty for the thesis' presets)."""
    return dict(PRESET_RUN.get(preset, {}).get("env", {}))


def scale_agent_config(config: Any, budget: Budget) -> Any:
    """The agent config for a budget (SPEC §5): episode-based schedules scaled to its length.

    - epsilon-decay per episode x 1500 / episodes (epsilon reaches its floor at the same fraction
      of training);
    - a target update every C episodes -> every C x episodes / 1500 (at least 1), so a short
      budget keeps the thesis' number of hard copies (1500 / 100 = 15 in the ``dqn`` preset)
      instead of one; per-episode soft updates (C = 1) stay per episode, per-step periods stay.

    Then the budget's ``agent_overrides`` are set as given, unless the config opts out
    (``budget_overrides=False``). The thesis budget (1500 episodes, no overrides) leaves the config
    unchanged.
    """
    names = {f.name for f in dataclasses.fields(config)}
    unknown = sorted(k for k, _ in budget.agent_overrides if k not in names)
    if unknown:
        raise ValueError(
            f"budget {budget.name!r} overrides unknown DQNConfig fields {unknown}; fields are {sorted(names)}"
        )
    overrides = {k: (tuple(v) if isinstance(v, list) else v) for k, v in budget.agent_overrides}
    if not getattr(config, "budget_overrides", True):
        overrides = {}
    if budget.episodes == REFERENCE_EPISODES:
        return dataclasses.replace(config, **overrides) if overrides else config
    changes: dict[str, Any] = {}
    if "epsilon_decay" in names:
        changes["epsilon_decay"] = budget.scaled_decay(config.epsilon_decay)
    if getattr(config, "target_update_per", "episode") == "episode" and "target_update_every" in names:
        value = config.target_update_every
        if isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value > 0:
            changes["target_update_every"] = budget.scaled_interval(value)
    return dataclasses.replace(config, **{**changes, **overrides})


def _map_label(map_value: Any) -> str:
    if _is_patrol_map(map_value):
        return str(getattr(map_value, "name", "custom"))
    if isinstance(map_value, Mapping) and _MAP_TAG in map_value:
        return str(map_value[_MAP_TAG].get("name", "custom"))
    if isinstance(map_value, (str, os.PathLike)):
        return Path(map_value).name or str(map_value)
    return str(map_value)


def _map_digest(map_value: Any) -> str:
    """sha256 of a map's flyable cells, interest and take-off cell (the data that shapes a run)."""
    from etnapatrol.maps import load_map

    patrol_map = map_value if _is_patrol_map(map_value) else load_map(map_value)
    h = hashlib.sha256()
    grid = np.ascontiguousarray(np.asarray(patrol_map.grid, dtype=np.uint8))
    interest = np.ascontiguousarray(np.asarray(patrol_map.interest, dtype=np.float64))
    h.update(repr(grid.shape).encode())
    h.update(grid.tobytes())
    h.update(interest.tobytes())
    transit = getattr(patrol_map, "transit", None)
    if transit is not None:
        h.update(np.ascontiguousarray(np.asarray(transit, dtype=np.uint8)).tobytes())
    h.update(repr(tuple(int(x) for x in patrol_map.takeoff) if patrol_map.takeoff is not None else None).encode())
    return h.hexdigest()[:16]


def infer_preset(agent_config: Any) -> str:
    """The preset an agent config comes from: its name, or the closest one + ``*`` if modified."""
    cls = type(agent_config)
    mine = dataclasses.asdict(agent_config)
    best_name, best_diff = "custom", None
    for name in _preset_names(cls):
        try:
            theirs = dataclasses.asdict(cls.preset(name))
        except Exception:  # noqa: BLE001 - a preset that fails to build matches nothing
            continue
        diff = sum(mine.get(k) != v for k, v in theirs.items())
        if best_diff is None or diff < best_diff:
            best_name, best_diff = name, diff
    if best_diff is None:
        return "custom"
    return best_name if best_diff == 0 else f"{best_name}*"


def _preset_names(cls: type) -> tuple[str, ...]:
    return tuple(getattr(_agent_module(), "PRESETS", ("dqn", "ddqn", "tuned")))


# --------------------------------------------------------------------------------------------
# Files: atomic writes, provenance
# --------------------------------------------------------------------------------------------


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def _atomic_path(target: Path) -> Iterator[Path]:
    """A temporary path beside ``target``; renamed onto it (after fsync) when the block succeeds.

    A crash at any point leaves either the old file or the new one at ``target``, never a part;
    the temporary file is removed if the block fails.
    """
    target = Path(target)
    fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.stem}.", suffix=f".tmp{target.suffix}")
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, target)
        _fsync_dir(target.parent)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def _write_json_atomic(path: Path, data: Any) -> None:
    with _atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True, allow_nan=True) + "\n")


def _torch_save_atomic(obj: Any, path: Path) -> None:
    import torch

    with _atomic_path(path) as tmp:
        torch.save(obj, tmp)


def _package_versions() -> dict[str, str | None]:
    from importlib import metadata

    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in ("etnapatrol", "numpy", "torch", "gymnasium"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            module = sys.modules.get(name)
            versions[name] = getattr(module, "__version__", None)
    return versions


def _git_commit(where: str | os.PathLike | None = None) -> dict[str, Any] | None:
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


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


# --------------------------------------------------------------------------------------------
# episodes.csv
# --------------------------------------------------------------------------------------------


def _format_value(value: Any) -> str:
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


def _truncate_episodes(path: Path, n_rows: int) -> None:
    """Keep the header and the first ``n_rows`` rows of ``episodes.csv`` (atomically)."""
    if not path.exists():
        if n_rows == 0:
            _write_episodes_header(path)
            return
        raise CheckpointError(
            f"{path} is missing but the checkpoint counts {n_rows} episodes; "
            f"{_RESTART_FIX}"
        )
    lines = path.read_text().splitlines(keepends=True)
    kept = lines[: n_rows + 1]
    if len(kept) < n_rows + 1 or (kept and not kept[-1].endswith("\n")):
        raise CheckpointError(
            f"{path} has fewer complete rows than the {n_rows} episodes of its checkpoint; "
            f"{_RESTART_FIX}"
        )
    with _atomic_path(path) as tmp:
        tmp.write_text("".join(kept))


def _write_episodes_header(path: Path) -> None:
    with _atomic_path(path) as tmp:
        tmp.write_text(",".join(EPISODE_COLUMNS) + "\n")


# --------------------------------------------------------------------------------------------
# Run
# --------------------------------------------------------------------------------------------


class Run:
    """A run folder: its config, its per-episode log, its weights.

    Attributes:
        path: the run folder ``runs_dir/<hash>``.
        config: the :class:`RunConfig`.
    """

    def __init__(self, path: str | os.PathLike, config: RunConfig | None = None):
        self.path = Path(path)
        if config is None:
            config = RunConfig.from_dict(_read_config_json(self.path)["run"])
        self.config = config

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
            raise CheckpointError(f"{path} is unreadable or truncated ({_one_line(exc)}); "
                                  f"{_RESTART_FIX}") from None
        if not isinstance(info, dict):
            raise CheckpointError(f"{path} holds {type(info).__name__}, not a JSON object; {_RESTART_FIX}")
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
        return _agent_module().DQNAgent.load(
            path, env=env if env is not None else self.make_env(), weights=which, **config_overrides
        )

    def __repr__(self) -> str:
        return f"Run({str(self.path)!r}, {self.config.describe()}, status={self.status})"


def _read_config_json(path: Path) -> dict[str, Any]:
    file = Path(path) / CONFIG_FILE
    try:
        return json.loads(file.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{file} does not exist: {path} is not a run folder") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{file} is not valid JSON ({exc}); delete the run folder to retrain it") from None


# --------------------------------------------------------------------------------------------
# Progress bar
# --------------------------------------------------------------------------------------------


def _in_notebook() -> bool:
    if "IPython" not in sys.modules:
        return False
    try:
        from IPython import get_ipython

        shell = get_ipython()
    except Exception:  # noqa: BLE001
        return False
    return shell is not None and type(shell).__name__ == "ZMQInteractiveShell"


def progress_enabled(progress: bool = True) -> bool:
    """Whether to show a progress bar: ``progress`` and (ETNAPATROL_PROGRESS=1, or a tty or notebook).

    ``ETNAPATROL_PROGRESS=0`` turns bars off everywhere (CI, papermill logs); ``=1`` forces them on.
    """
    if not progress:
        return False
    flag = os.environ.get("ETNAPATROL_PROGRESS", "").strip().lower()
    if flag in {"0", "false", "no", "off"}:
        return False
    if flag in {"1", "true", "yes", "on"}:
        return True
    return _in_notebook() or bool(getattr(sys.stderr, "isatty", lambda: False)())


def _make_bar(enabled: bool, total: int, initial: int, desc: str, unit: str = "ep") -> Any:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    # In a notebook every refresh is kept in the cell's output: refresh rarely there.
    mininterval = 5.0 if _in_notebook() else 0.5
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, mininterval=mininterval, dynamic_ncols=True)


def _episode_note(run_hash: str, episode: int, total: int, filtered: float | None,
                  record: Mapping[str, Any]) -> dict[str, Any]:
    """What one logged episode tells a plan's bar (:func:`train_many`): picklable plain data."""
    kappa, sps = record.get("kappa"), record.get("sps")
    return {"run": run_hash, "episode": int(episode), "episodes": int(total),
            "filtered_reward": None if filtered is None else float(filtered),
            "kappa": None if kappa is None else float(kappa), "sps": None if sps is None else float(sps)}


def _plan_postfix(note: Mapping[str, Any], running: int = 1) -> dict[str, str]:
    """The plan bar's postfix: the current run's episode, filtered reward, kappa and steps/s."""
    def fmt(value, spec):
        return "-" if value is None else format(value, spec)

    postfix = {"run": note["run"], "episode": f"{note['episode']}/{note['episodes']}",
               "filtered reward": fmt(note["filtered_reward"], ".2f"), "kappa": fmt(note["kappa"], ".2f"),
               "steps/s": fmt(note["sps"], ".0f")}
    if running > 1:
        postfix["training"] = str(running)
    return postfix


# --------------------------------------------------------------------------------------------
# train
# --------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _run_lock(run_dir: Path) -> Iterator[None]:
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


def load_checkpoint(path: str | os.PathLike, run_hash: str | None = None) -> dict[str, Any]:
    """Read a ``checkpoint.pt`` (``weights_only=True``); :class:`CheckpointError` if unusable."""
    import torch

    path = Path(path)
    fix = _RESTART_FIX
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same user problem
        raise CheckpointError(f"checkpoint {path} is corrupt or unreadable ({_one_line(exc)}); {fix}") from exc
    if not isinstance(state, dict) or not {"format", "episode", "csv_rows", "agent"} <= set(state):
        raise CheckpointError(f"checkpoint {path} is not an etnapatrol training checkpoint; {fix}")
    if state["format"] != _CHECKPOINT_FORMAT:
        raise CheckpointError(f"checkpoint {path} has format {state['format']}, expected {_CHECKPOINT_FORMAT}; {fix}")
    if run_hash is not None and state.get("run_hash") != run_hash:
        raise CheckpointError(f"checkpoint {path} belongs to run {state.get('run_hash')}, not {run_hash}; {fix}")
    return state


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
        self.filtered = _filter_step(self.filtered, reward)
        self.rows += 1
        values = {
            **{k: record.get(k) for k in EPISODE_COLUMNS},
            "episode": int(agent.episode),
            "reward": reward,
            "filtered_reward": self.filtered,
            "env_steps": record.get("env_steps_total", record.get("env_steps")),
            "wall_time": self.wall_time(),
        }
        self.file.write(",".join(_format_value(values[c]) for c in EPISODE_COLUMNS) + "\n")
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
        if self.listener is not None or _episode_queue is not None:
            note = _episode_note(self.run_hash, int(agent.episode), self.total, self.filtered, record)
            if self.listener is not None:
                self.listener(note)
            if _episode_queue is not None:
                with contextlib.suppress(Exception):
                    _episode_queue.put_nowait(note)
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
            "format": _CHECKPOINT_FORMAT,
            "run_hash": self.run_hash,
            "episode": int(agent.episode),
            "csv_rows": int(self.rows),
            "filtered_reward": float("nan") if self.filtered is None else float(self.filtered),
            "wall_time": float(self.wall_time()),
            "agent": agent.checkpoint_state(),
        }
        _torch_save_atomic(state, self.run_dir / CHECKPOINT_FILE)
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
        from etnapatrol.metrics import LOWER_IS_BETTER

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
        from etnapatrol.evaluation import evaluate_policy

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
    with _atomic_path(run_dir / AGENT_FILE) as tmp:
        agent.save(tmp)


def _apply_device(config: RunConfig, device: str | None) -> RunConfig:
    if device is None:
        return config
    names = {f.name for f in dataclasses.fields(config.agent)}
    if "device" not in names:
        raise ValueError(f"DQNConfig has no device field; cannot train on {device!r}")
    return config.replace(agent=dataclasses.replace(config.agent, device=device))


def _as_run_config(config: RunConfig | Mapping[str, Any]) -> RunConfig:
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
    run_config = _apply_device(_as_run_config(run_config), device)
    agent_config = run_config.agent_config()
    validate = getattr(agent_config, "validate", None)
    if callable(validate):
        validate()
    env = run_config.make_training_env()
    agent = _agent_module().DQNAgent(env, agent_config, seed=run_config.seed)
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
    run_config = _apply_device(_as_run_config(run_config), device)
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


def _train_locked(run: Run, run_config: RunConfig, agent: Any, *, resume: bool, progress: bool,
                  checkpoint_every: int, force: bool, keep_checkpoint: bool = True,
                  on_episode: Any = None) -> None:
    run_dir, run_hash = run.path, run.hash
    run_dir.mkdir(parents=True, exist_ok=True)
    with _run_lock(run_dir):
        checkpoint_path = run_dir / CHECKPOINT_FILE
        if run.is_done and not force:  # finished by another process while we prepared
            return
        if force or not resume or not checkpoint_path.exists():
            _start_fresh(run_dir, run_config, run_hash)
            rows, filtered, wall_offset = 0, None, 0.0
        else:
            state = load_checkpoint(checkpoint_path, run_hash)
            try:
                agent.restore_checkpoint(state["agent"])
            except Exception as exc:  # noqa: BLE001
                raise CheckpointError(
                    f"checkpoint {checkpoint_path} does not fit this run's agent ({_one_line(exc)}); {_RESTART_FIX}"
                ) from exc
            rows = int(state["csv_rows"])
            _truncate_episodes(run_dir / EPISODES_FILE, rows)
            filtered = None if math.isnan(state["filtered_reward"]) else float(state["filtered_reward"])
            wall_offset = float(state.get("wall_time", 0.0))

        total = run_config.budget.episodes
        bar = _make_bar(progress_enabled(progress), total, int(agent.episode), f"run {run_hash}")
        evaluator = (_KeepBestEvaluator(run_dir, run_config, agent.config, int(agent.episode))
                     if agent.config.keep_best == "evaluation" else None)
        log = _EpisodeLog(run_dir, run_hash, rows, filtered, wall_offset, checkpoint_every, bar,
                          n_envs=run_config.num_envs, evaluator=evaluator, total=total, listener=on_episode)
        try:
            remaining = total - int(agent.episode)
            if remaining > 0:
                agent.learn(remaining, callback=log)
            if log.last_checkpoint_rows != log.rows or not checkpoint_path.exists():
                log.checkpoint(agent)  # the final state (agent.pt too)
        finally:
            log.close()
            if bar is not None:
                bar.close()
        episodes = read_episodes(run_dir / EPISODES_FILE)
        _write_json_atomic(
            run_dir / DONE_FILE,
            {
                "run_hash": run_hash,
                "episodes": int(agent.episode),
                "env_steps": int(episodes["env_steps"][-1]) if len(episodes["env_steps"]) else 0,
                "best_reward": float(np.nanmax(episodes["reward"])) if len(episodes["reward"]) else None,
                "final_filtered_reward": float(episodes["filtered_reward"][-1]) if len(episodes["reward"]) else None,
                "wall_time": log.wall_time(),
                "finished": _now(),
            },
        )
        if not keep_checkpoint:
            with contextlib.suppress(FileNotFoundError):
                checkpoint_path.unlink()


def _close_env(env: Any) -> None:
    with contextlib.suppress(Exception):
        env.close()


def _check_done(run: Run, run_hash: str) -> None:
    """A finished run is returned from the cache only if its done.json and agent.pt are whole."""
    info = run.done_info or {}
    if info.get("run_hash") not in (None, run_hash):
        raise CheckpointError(
            f"{run.path / DONE_FILE} names run {info.get('run_hash')}, not {run_hash}; {_RESTART_FIX}"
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
            problem = f"is truncated or not a torch file ({_one_line(exc)})"
    if problem:
        raise CheckpointError(f"run {run_hash} is finished but its weights {agent_path} {problem}; "
                              f"{_RESTART_FIX.replace('delete it', 'delete the run folder')}")


def _start_fresh(run_dir: Path, run_config: RunConfig, run_hash: str) -> None:
    for name in (CHECKPOINT_FILE, DONE_FILE, EPISODES_FILE, AGENT_FILE, EVALUATIONS_FILE):
        with contextlib.suppress(FileNotFoundError):
            (run_dir / name).unlink()
    _write_json_atomic(
        run_dir / CONFIG_FILE,
        {
            "run_hash": run_hash,
            "run": run_config.to_dict(),
            "description": run_config.describe(),
            "budget": str(run_config.budget),
            "seed": run_config.seed,
            "agent_config_scaled": _jsonable(dataclasses.asdict(run_config.agent_config()), "agent"),
            "env_kwargs": _jsonable(run_config.env_kwargs(), "env"),
            "map_digest": run_config.hash_payload()["map_digest"],
            "versions": _package_versions(),
            "git": _git_commit(),
            "created": _now(),
        },
    )
    _write_episodes_header(run_dir / EPISODES_FILE)


# --------------------------------------------------------------------------------------------
# train_many
# --------------------------------------------------------------------------------------------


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


def _train_in_worker(config_data: dict[str, Any], runs_dir: str, kwargs: dict[str, Any]) -> str:
    run = train(RunConfig.from_dict(config_data), runs_dir, progress=False, **kwargs)
    return str(run.path)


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


class _PlanBar:
    """:func:`train_many`'s bar: runs done of runs planned in its description, the current run's
    episode, filtered reward, kappa and steps/s after it; the bar itself moves with the episodes
    (a run in training counts for its share of episodes done), so it never sits at 0% for the
    length of a run. Does nothing when ``enabled`` is False."""

    def __init__(self, enabled: bool, planned: int, done: int):
        self.planned, self.done = planned, done
        self.share: dict[str, float] = {}  # run hash -> share of its episodes done
        self.bar = _make_bar(enabled, planned, done, self._description(), unit="run")
        if self.bar is not None:
            self.bar.bar_format = "{desc}: {percentage:3.0f}%|{bar}| [{elapsed}<{remaining}{postfix}]"
            self.bar.refresh()

    def _description(self) -> str:
        return f"{self.done} of {self.planned} runs done"

    def episode(self, note: Mapping[str, Any], running: int = 1) -> None:
        if self.bar is None:
            return
        self.share[note["run"]] = note["episode"] / max(1, note["episodes"])
        self.bar.set_postfix(_plan_postfix(note, running), refresh=False)
        self._move()

    def run_done(self, run_hash: str) -> None:
        self.share.pop(run_hash, None)
        self.done += 1
        if self.bar is not None:
            self.bar.set_description_str(self._description(), refresh=False)
            self._move()

    def _move(self) -> None:
        # update() redraws only when tqdm's mininterval has passed (a notebook keeps every redraw)
        self.bar.update(min(self.planned, self.done + sum(self.share.values())) - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _train_in_pool(pending: Mapping[str, RunConfig], runs_dir: Path, workers: int, kwargs: dict[str, Any],
                   failures: dict[str, BaseException], bar: _PlanBar) -> None:
    """:func:`train_many` with ``workers`` spawned processes; failures are collected by hash."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, wait

    context = multiprocessing.get_context("spawn")
    episode_queue = context.Queue()
    try:
        with ProcessPoolExecutor(
            max_workers=min(workers, len(pending)),
            mp_context=context,
            initializer=_init_worker,
            initargs=(episode_queue,),
        ) as pool:
            futures = {pool.submit(_train_in_worker, c.to_dict(), str(runs_dir), kwargs): h
                       for h, c in pending.items()}
            waiting = set(futures)
            try:
                while waiting:
                    done_now, waiting = wait(waiting, timeout=1.0, return_when=FIRST_COMPLETED)
                    for note in _drain(episode_queue):
                        bar.episode(note, running=min(workers, len(waiting) + len(done_now)))
                    for future in done_now:
                        try:
                            future.result()
                        except Exception as exc:  # noqa: BLE001 - reported below with its hash
                            failures[futures[future]] = exc
                        bar.run_done(futures[future])
            except BaseException:
                # Interrupted (Ctrl-C, a notebook's stop button): stop the workers now rather
                # than wait for their runs; each resumes from its last checkpoint next time.
                _stop_workers(pool)
                raise
    finally:
        episode_queue.close()


def train_many(
    run_configs: Iterable[RunConfig | Mapping[str, Any]],
    runs_dir: str | os.PathLike = "runs",
    *,
    workers: int = 2,
    progress: bool = True,
    resume: bool = True,
    checkpoint_every: int = 10,
    device: str | None = None,
    keep_checkpoint: bool = True,
) -> list[Run]:
    """Train independent runs in ``workers`` processes; return their Runs in input order.

    Finished runs are cache hits and start no process; the same config given twice trains once.
    Each worker runs torch on one thread (spawned processes, safe in notebooks); one bar stands
    for the whole plan: runs done of runs planned (cached ones count as done), with the current
    run's hash, episode, filtered reward, kappa and steps/s. With ``workers=1`` the runs train
    here, one after the other. One failing run does not stop the others: when all are done,
    :class:`TrainManyError` names each failed run's hash and carries the finished Runs.
    ``keep_checkpoint=False`` removes each finished run's ``checkpoint.pt`` (see :func:`train`).

    In a script, call it under ``if __name__ == "__main__":`` (spawned workers import the script).
    """
    configs = [_apply_device(_as_run_config(c), device) for c in run_configs]
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    runs_dir = Path(runs_dir)
    hashes = [c.run_hash() for c in configs]
    pending: dict[str, RunConfig] = {}
    for h, c in zip(hashes, configs):
        if not Run(runs_dir / h, c).is_done:
            pending.setdefault(h, c)
    planned = len(set(hashes))
    kwargs = {"resume": resume, "checkpoint_every": checkpoint_every, "keep_checkpoint": keep_checkpoint}
    failures: dict[str, BaseException] = {}
    bar = _PlanBar(progress_enabled(progress) and bool(pending), planned, planned - len(pending))
    try:
        if workers == 1 or len(pending) <= 1:
            # In this process, one run after the other.
            for h, c in pending.items():
                try:
                    train(c, runs_dir, progress=False, on_episode=bar.episode, **kwargs)
                except Exception as exc:  # noqa: BLE001 - reported below with its hash
                    failures[h] = exc
                bar.run_done(h)
        else:
            _train_in_pool(pending, runs_dir, workers, kwargs, failures, bar)
    finally:
        bar.close()
    runs: list[Run | None] = [
        None if h in failures else Run(runs_dir / h, c) for h, c in zip(hashes, configs)
    ]
    if failures:
        raise TrainManyError(failures, runs)
    return [r for r in runs if r is not None]


# --------------------------------------------------------------------------------------------
# list_runs
# --------------------------------------------------------------------------------------------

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
                "map": _map_label(config.env.get("map")),
                "preset": infer_preset(config.agent),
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
