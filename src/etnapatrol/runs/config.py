"""What determines a run's result: :class:`RunConfig`, its hash and the presets' env settings.

A run is data: the environment's keyword arguments, the agent's
:class:`~etnapatrol.learning.config.DQNConfig`, the :class:`~etnapatrol.runs.budgets.Budget`, the seed and the
number of parallel envs. :meth:`RunConfig.run_hash` names the run folder (the cache key);
:func:`scale_agent_config` fits the agent's episode-based schedules to a budget.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .budgets import BUDGETS, Budget, REFERENCE_EPISODES, get_budget
from .configjson import MAP_TAG, field_types, is_patrol_map, is_tuple_type, jsonable, map_from_json

__all__ = [
    "infer_preset",
    "map_label",
    "preset_budget",
    "preset_env",
    "preset_law",
    "preset_law_args",
    "PRESET_RUN",
    "RunConfig",
    "scale_agent_config",
]


_HASH_LENGTH = 12


#: Agent fields added after runs were first cached, with their defaults: they enter a run's hash
#: only when set to something else, so that every run cached before them keeps its hash. Both
#: choose *how* the gradient step is computed (the same update to float32 rounding).
_HASH_NEUTRAL_DEFAULTS = {"fused_update": True, "target_cache": True, "keep_best": "reward",
                          "eval_every": 10, "eval_episodes": 8, "eval_metric": "weighted_idleness",
                          "budget_overrides": True, "augment": "none",
                          "bootstrap_truncation": True, "mask_illegal": False}


def _agent_config_class():
    # imported when first needed: the agent's config imports torch, which a run's hash does not need
    from ..learning.config import DQNConfig

    return DQNConfig


def _agent_config_from_dict(data: Mapping[str, Any]) -> Any:
    """A DQNConfig from its ``asdict`` (JSON lists back to tuples where the field is a tuple)."""
    cls = _agent_config_class()
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(
            f"agent config has unknown fields {unknown}; DQNConfig fields are {sorted(names)}"
        )
    types = field_types(cls)
    kwargs = {}
    for k, v in data.items():
        if isinstance(v, list) and is_tuple_type(types.get(k)):
            v = tuple(v)
        kwargs[k] = v
    return cls(**kwargs)


@dataclass(frozen=True)
class RunConfig:
    """Everything that determines a training run's result; its hash names the run folder.

    Attributes:
        env: keyword arguments of :class:`~etnapatrol.problem.env.PatrolEnv` (``map``, ``relevance``,
            ``obs``, ``start`` and any SPEC environment parameter), except ``max_steps``, which
            the budget sets. ``map`` is a map name, a map folder or a ``PatrolMap``.
        agent: the agent's :class:`~etnapatrol.learning.config.DQNConfig` at the thesis' scale (epsilon-decay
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
        jsonable(env, "RunConfig.env")  # fail now, not when the run is written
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
        budget = preset_budget(preset, budget)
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

    def final_epsilon(self) -> float:
        """Epsilon at the end of training: ``max(floor, start - decay * episodes)`` of the scaled
        schedule, the exploration rate the thesis' own tests ran at (the ``thesis`` protocol)."""
        cfg = self.agent_config()
        return float(max(cfg.epsilon_floor, cfg.epsilon_start - cfg.epsilon_decay * self.budget.episodes))

    def make_env(self, **overrides: Any) -> Any:
        """One ``PatrolEnv`` with this run's parameters (``overrides`` change some)."""
        from etnapatrol.problem.env import PatrolEnv

        return PatrolEnv(**{**self.env_kwargs(), **overrides})

    def make_training_env(self) -> Any:
        """The env the agent trains on: a ``PatrolEnv``, or a ``PatrolVectorEnv`` for num_envs > 1."""
        if self.num_envs == 1:
            return self.make_env()
        from etnapatrol.problem.env import PatrolVectorEnv

        return PatrolVectorEnv(num_envs=self.num_envs, **self.env_kwargs())

    # -- serialisation and hash -----------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data; ``RunConfig.from_dict(c.to_dict()) == c``."""
        return {
            "env": jsonable(self.env, "RunConfig.env"),
            "agent": jsonable(dataclasses.asdict(self.agent), "RunConfig.agent"),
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
            k: (map_from_json(v) if isinstance(v, Mapping) and MAP_TAG in v else v)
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

        A map is named by its folder's name (whatever path reached it); its digest makes a changed
        map file a new run. Agent fields
        of ``_HASH_NEUTRAL_DEFAULTS`` at their default are left out (older runs keep their hash).
        """
        payload = self.to_dict()
        map_value = payload["env"].get("map")
        if isinstance(map_value, (str, os.PathLike)):
            # by the folder's name, not the path typed: `--map area` here and `--map ../A/area`
            # from another folder are one run (the digest below tells two contents apart)
            payload["env"]["map"] = Path(map_value).name or str(map_value)
        for name, default in _HASH_NEUTRAL_DEFAULTS.items():
            if payload["agent"].get(name, default) == default:
                payload["agent"].pop(name, None)
        payload["map_digest"] = _map_digest(self.env.get("map", "etna"))
        return payload

    def run_hash(self) -> str:
        """Short sha256 of the canonical JSON (sorted keys) of :meth:`hash_payload`."""
        text = json.dumps(self.hash_payload(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode()).hexdigest()[:_HASH_LENGTH]

    def budget_label(self) -> str:
        """The budget as this run trains at it: ``str(budget)`` with only the overrides its agent
        holds; an override its preset opts out of (the ``patrol`` preset trains in fp32 at one
        gradient step a move at ``quick``) is named with the value the agent trains at instead."""
        agent = self.agent_config()
        held = [(k, v) for k, v in self.budget.agent_overrides if getattr(agent, k, v) == v]
        dropped = [(k, v) for k, v in self.budget.agent_overrides if getattr(agent, k, v) != v]
        text = f"{self.budget.name} ({self.budget.episodes} episodes x {self.budget.max_steps} moves"
        text += "".join(f", {k}={v!r}" for k, v in held)
        if dropped:
            text += "; the preset trains at " + ", ".join(f"{k}={getattr(agent, k)!r}" for k, _ in dropped)
            text += " (not the budget's " + ", ".join(f"{k}={v!r}" for k, v in dropped) + ")"
        return text + ")"

    @property
    def preset(self) -> str:
        """The preset the run was made from: :func:`infer_preset` of its agent, and ``general``
        for the patrol's agent trained on a pool of maps (the two share their agent config)."""
        preset = infer_preset(self.agent)
        return "general" if preset == "patrol" and "pool" in self.env else preset

    def describe(self) -> str:
        """One line for messages: map, preset, obs, relevance, budget, seed."""
        return (
            f"map={map_label(self.env.get('map'))} preset={self.preset} "
            f"obs={self.env.get('obs', '?')} relevance={self.env.get('relevance', '?')} "
            f"budget={self.budget.name} seed={self.seed}"
        )


#: What a preset sets beyond its DQNConfig: environment parameters and parallel envs. The
#: appendix code ran the ancestor's environment, whose reward scale ([-6, 5], illegal -10) its
#: reported rewards (Fig. 5.15: about 700) need; the patrol agent reads the drone-centred view,
#: learns from the relevance each move collects (an empty cell costs r_min = -0.5, so that a loop
#: over just-visited cells is paid for: with r_min = 0 the greedy policy looped on 40% of its
#: moves) with r_max for every first visit (Table 4.1 read literally: under eq. 4.4 a first visit
#: to a cell of interest 64 earns -0.124, and the agent left the low-interest rim unvisited), and
#: collects with 8 envs. At ``quick`` it trains 160 episodes, not 80 (48,000 moves and gradient
#: steps: 815 to 957 s a run in the records, two runs sharing the 2 cores, so up to a minute
#: beyond the 15 its issue allowed): its held-out
#: evaluations still improved at episode 80, and twice the data at half the gradient steps per
#: move (the same cost) was worse than twice both (Alps seed 3: kappa 0.912 against 0.936).
PRESET_RUN: dict[str, dict[str, Any]] = {
    "appendix": {"env": {"preset": "ancestor"}},
    "appendix-tuned": {"env": {"preset": "ancestor"}},
    "patrol": {"env": {"obs": "ego", "reward": "relevance", "r_min": -0.5, "first_visit_reward": "max"},
               "num_envs": 8, "episodes": {"quick": 160}},
}
PRESET_RUN["fleet"] = PRESET_RUN["patrol"]  # per drone; its same-cell rule: etnapatrol.fleet.learning
#: The general patrol (issue 21, item 6; docs/general.md): the patrol agent on a pool of maps, each
#: reset drawing one (the shipped maps in their 8 symmetries and 16 random maps of 10 to 20 cells a
#: side), through a drone-centred window of 20 x 20 cells, so that it flies any map that fits the
#: window without retraining. Its figures on unseen maps are not measured yet.
GENERAL_WINDOW = (20, 20)
PRESET_RUN["general"] = {
    "env": {**PRESET_RUN["patrol"]["env"], "window": list(GENERAL_WINDOW),
            "pool": {"shipped": ["etna", "alps"], "symmetric": True, "generated": 16, "seed": 0,
                     "sides": [10, 20], "window": list(GENERAL_WINDOW)}},
    "num_envs": 8, "episodes": {"quick": 160}}


def preset_budget(preset: str, budget: str | Budget) -> Budget:
    """The budget a preset trains at: a named budget with the preset's own number of episodes
    where :data:`PRESET_RUN` gives one (``"episodes": {budget name: episodes}``), else ``budget``.

    The moves per episode and the budget's overrides stay; a custom budget (``--episodes``) is
    taken as given.
    """
    resolved = get_budget(budget)
    episodes = PRESET_RUN.get(preset, {}).get("episodes", {}).get(resolved.name)
    if episodes is None or resolved != BUDGETS.get(resolved.name):
        return resolved
    return dataclasses.replace(resolved, episodes=int(episodes))


def preset_env(preset: str) -> dict[str, Any]:
    """The environment parameters that come with an agent preset (empty for the thesis' presets)."""
    return dict(PRESET_RUN.get(preset, {}).get("env", {}))


def preset_law(preset: str) -> dict[str, Any]:
    """The reward law a preset trains under: its environment settings that are dynamics parameters
    (:class:`etnapatrol.problem.dynamics.PatrolParams`) and differ from the defaults, e.g. the
    patrol preset's ``{"reward": "relevance", "first_visit_reward": "max"}`` (its r_min = -0.5 is
    the default); the classical policies run on it to be compared with the preset's agents on their
    own law."""
    import dataclasses

    from ..problem.dynamics import PatrolParams

    defaults = {f.name: f.default for f in dataclasses.fields(PatrolParams)}
    return {k: v for k, v in preset_env(preset).items() if k in defaults and v != defaults[k]}


def preset_law_args(preset: str) -> tuple[str, ...]:
    """:func:`preset_law` as ``etnapatrol`` command arguments: ``("--set", "r_min=-0.5", ...)``."""
    return tuple(arg for k, v in preset_law(preset).items() for arg in ("--set", f"{k}={v}"))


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


def map_label(map_value: Any) -> str:
    if is_patrol_map(map_value):
        return str(getattr(map_value, "name", "custom"))
    if isinstance(map_value, Mapping) and MAP_TAG in map_value:
        return str(map_value[MAP_TAG].get("name", "custom"))
    if isinstance(map_value, (str, os.PathLike)):
        return Path(map_value).name or str(map_value)
    return str(map_value)


def _map_digest(map_value: Any) -> str:
    """sha256 of a map's flyable cells, interest and take-off cell (the data that shapes a run)."""
    from etnapatrol.problem.maps import load_map

    patrol_map = map_value if is_patrol_map(map_value) else load_map(map_value)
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
    from ..learning.config import PRESETS

    return tuple(PRESETS)
