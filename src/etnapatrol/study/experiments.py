"""The experiments: every training run of the study (:class:`Experiment`, one
:class:`~etnapatrol.runs.config.RunConfig` per seed), the one-parameter sweeps of thesis 5.4
(:class:`Sweep`), the reward laws of notebook 06, the runs each notebook trains, and the budgets
they train and evaluate at."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from .figures import NOTEBOOKS, check_notebook

__all__ = [
    "BUDGET_AGENT_OVERRIDES",
    "BUDGET_NAMES",
    "BUDGET_RANK",
    "EXPERIMENTS",
    "Experiment",
    "FEW_SEEDS",
    "MAP_PARAMETERS",
    "NOTEBOOK_EXPERIMENTS",
    "NOTEBOOK_FIRST_SEED_EXPERIMENTS",
    "STUDY_SEEDS",
    "REWARD_LAWS",
    "REWARD_SWEEPS",
    "SWEEPS",
    "Sweep",
    "eval_episodes",
    "few_seeds",
    "notebook_run_configs",
    "reward_law_experiments",
]

_NB1, _NB2, _NB3, _NB4, _NB5, _NB6, _NB7 = NOTEBOOKS


BUDGET_NAMES = ("smoke", "quick", "study", "thesis")
#: Larger budgets rank higher: a figure made at a smaller budget never replaces one of a larger.
BUDGET_RANK = {"smoke": 0, "quick": 1, "study": 2, "thesis": 3}


@dataclass(frozen=True)
class Experiment:
    """One training setting of the study; :meth:`run_configs` gives one RunConfig per seed.

    Attributes:
        name: registry key (``"ddqn_batch_32"``).
        label: legend text (``"batch 32"``).
        preset: agent preset (``dqn``, ``ddqn``, ``tuned``; SPEC §4).
        obs: observation (``rgb`` or ``position``; thesis 5.1.1).
        relevance: ``interest`` or ``homogeneous`` (thesis 5.1 / 5.2).
        map: map name (``etna``, ``alps``).
        agent: DQNConfig overrides at the thesis' scale, as sorted (name, value) pairs.
        env: environment overrides (reward parameters), as sorted (name, value) pairs.
    """

    name: str
    label: str
    preset: str = "ddqn"
    obs: str = "rgb"
    relevance: str = "interest"
    map: str = "etna"
    agent: tuple[tuple[str, Any], ...] = ()
    env: tuple[tuple[str, Any], ...] = ()

    def run_config(self, budget: Any, seed: int = 0) -> Any:
        from ..runs.budgets import get_budget
        from ..runs.config import RunConfig

        agent = {**BUDGET_AGENT_OVERRIDES.get(get_budget(budget).name, {}), **dict(self.agent)}
        env = dict(self.env)
        return RunConfig.create(map=self.map, preset=self.preset, obs=self.obs, relevance=self.relevance,
                                budget=budget, seed=int(seed), agent=agent, env_preset=env.pop("preset", None),
                                **env)

    def run_configs(self, budget: Any, seeds: Sequence[int]) -> list[Any]:
        return [self.run_config(budget, s) for s in seeds]


#: notebook -> the map its ``map`` parameter replaces (the map of the thesis in that role): 01
#: draws the gridmap figures of Etna, 05 transfers the tuned DDQN from Etna to the Alps.
MAP_PARAMETERS: dict[str, str] = {_NB1: "etna", _NB5: "alps"}


#: DQNConfig fields every run of the study takes at a budget, before the experiment's own
#: (e.g. ``{"quick": {"bf16": True}}`` for the AMX speed-up, or a ``replay_ratio`` below the
#: thesis' 1). Empty: every budget trains the thesis' algorithm, only shorter (SPEC §5).
BUDGET_AGENT_OVERRIDES: dict[str, dict[str, Any]] = {}


def _exp(name, label, preset="ddqn", obs="rgb", relevance="interest", map="etna", agent=None, env=None):
    return Experiment(name, label, preset, obs, relevance, map,
                      tuple(sorted((agent or {}).items())), tuple(sorted((env or {}).items())))


@dataclass(frozen=True)
class Sweep:
    """A one-parameter study around the nominal values of Table 4.2 (thesis 5.4).

    ``points`` are (value, experiment name) pairs in the thesis' order, the nominal one included;
    ``training_figure`` / ``merit_figure`` are the ids of its two figures.
    """

    parameter: str
    title: str
    points: tuple[tuple[Any, str], ...]
    nominal: Any
    training_figure: str
    merit_figure: str


_EXPERIMENT_LIST: list[Experiment] = [
    _exp("dqn_position", "DQN, s = position", preset="dqn", obs="position", relevance="homogeneous"),
    _exp("dqn_rgb", "DQN, s = RGB", preset="dqn", obs="rgb", relevance="homogeneous"),
    _exp("dqn_interest", "DQN", preset="dqn"),
    _exp("ddqn_interest", "DDQN"),
    _exp("tuned_etna", "tuned DDQN, Etna", preset="tuned"),
    _exp("tuned_alps", "tuned DDQN, Alps", preset="tuned", map="alps"),
    # Beyond the thesis: the agent that learns the patrol (drone-centred view, relevance reward).
    _exp("patrol_etna", "patrol DDQN, Etna", preset="patrol", obs="ego"),
    _exp("patrol_alps", "patrol DDQN, Alps", preset="patrol", obs="ego", map="alps"),
    # Beyond the thesis: one patrol agent for many maps (issue 21, item 6; its pool includes Etna's
    # and the Alps' eight symmetries; RunConfig.create(map="etna", preset="general") as
    # scripts/general_goal.py trains it).
    _exp("general", "general DDQN (one agent, many maps)", preset="general", obs="ego"),
]
#: Beyond the thesis: the patrol agent trained under each reward law (notebook 06, first seed).
#: Each law is the patrol preset's environment with these parameters changed; {} is its own law.
#: (The relevance law R(p') with first visits by eq. 4.4 is the thesis' law here: s_reset = 0,
#: tested in tests/test_dynamics.py, so it is not trained twice.)
REWARD_LAWS: dict[str, dict[str, Any]] = {
    "thesis (gradient)": {"reward": "gradient", "r_min": -0.5, "first_visit_reward": "gradient"},
    "ancestor scale": {"preset": "ancestor", "reward": "gradient", "r_min": -6.0, "first_visit_reward": "gradient"},
    "first visit = r_max (patrol)": {},
}
for _i, (_law, _env) in enumerate(REWARD_LAWS.items()):
    if _env:
        _EXPERIMENT_LIST.append(_exp(f"patrol_etna_reward_{_i}", f"patrol DDQN, {_law}", preset="patrol",
                                     obs="ego", env=_env))
_BATCHES = (32, 64, 128, 256, 512)
_LEARNING_RATES = (1e-1, 1e-2, 1e-3, 1e-4)
_EPSILON_DECAYS = (2e-3, 1e-3, 7e-4)
_NETWORK_SIZES = (2.0, 1.0, 0.5, 0.25, 0.1)
#: Beyond the thesis: the reward parameters it names as critical (4.2.1) but never varies;
#: the nominal values are C_illegal = 5, r_max = 1, r_min = -0.5.
_REWARD_POINTS = {"illegal_penalty": (1.0, 5.0, 10.0), "r_max": (1.0, 2.0), "r_min": (-1.0, -0.5, 0.0)}
_NOMINAL = {"batch_size": 256, "learning_rate": 1e-3, "epsilon_decay": 7e-4, "network_size": 1.0,
            "illegal_penalty": 5.0, "r_max": 1.0, "r_min": -0.5}


def _sweep_name(parameter: str, value: Any) -> str:
    return "ddqn_interest" if value == _NOMINAL[parameter] else f"ddqn_{parameter}_{value:g}"


for _b in _BATCHES:
    if _b != _NOMINAL["batch_size"]:
        _EXPERIMENT_LIST.append(_exp(_sweep_name("batch_size", _b), f"batch {_b}", agent={"batch_size": _b}))
for _lr in _LEARNING_RATES:
    if _lr != _NOMINAL["learning_rate"]:
        _EXPERIMENT_LIST.append(_exp(_sweep_name("learning_rate", _lr), f"learning rate {_lr:g}",
                                     agent={"learning_rate": _lr}))
for _eps in _EPSILON_DECAYS:
    if _eps != _NOMINAL["epsilon_decay"]:
        _EXPERIMENT_LIST.append(_exp(_sweep_name("epsilon_decay", _eps), f"epsilon-decay {_eps:g}",
                                     agent={"epsilon_decay": _eps}))
for _size in _NETWORK_SIZES:
    if _size != _NOMINAL["network_size"]:
        _EXPERIMENT_LIST.append(_exp(_sweep_name("network_size", _size), f"size x{_size:g}",
                                     agent={"network_size": _size}))
_REWARD_SYMBOL = {"illegal_penalty": "C_illegal", "r_max": "r_max", "r_min": "r_min"}
for _param, _values in _REWARD_POINTS.items():
    for _v in _values:
        if _v != _NOMINAL[_param]:
            _EXPERIMENT_LIST.append(_exp(_sweep_name(_param, _v), f"{_REWARD_SYMBOL[_param]} = {_v:g}",
                                         env={_param: _v}))

#: experiment name -> :class:`Experiment`.
EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in _EXPERIMENT_LIST}


def _sweep(parameter, title, values, training_figure, merit_figure) -> Sweep:
    return Sweep(parameter, title, tuple((v, _sweep_name(parameter, v)) for v in values), _NOMINAL[parameter],
                 training_figure, merit_figure)


#: The sweeps of notebook 04 (thesis 5.4.1 to 5.4.4, then the reward parameters, beyond).
SWEEPS: dict[str, Sweep] = {
    "batch_size": _sweep("batch_size", "batch size", _BATCHES, "5.19", "5.20"),
    "learning_rate": _sweep("learning_rate", "learning rate", _LEARNING_RATES, "5.21", "5.22"),
    "epsilon_decay": _sweep("epsilon_decay", "epsilon-decay", _EPSILON_DECAYS, "5.23", "5.24"),
    "network_size": _sweep("network_size", "network size", _NETWORK_SIZES, "5.26", "5.27"),
}
#: The reward-parameter sweeps (beyond the thesis), drawn together in two figures.
REWARD_SWEEPS: dict[str, Sweep] = {
    p: _sweep(p, _REWARD_SYMBOL[p], v, "beyond.reward_training", "beyond.reward_merit")
    for p, v in _REWARD_POINTS.items()
}

#: notebook -> the experiments it trains (shared ones are trained once, through the run cache).
NOTEBOOK_EXPERIMENTS: dict[str, tuple[str, ...]] = {
    _NB1: (),
    _NB2: ("dqn_position", "dqn_rgb"),
    _NB3: ("dqn_interest", "ddqn_interest"),
    _NB4: tuple(dict.fromkeys(
        [name for s in SWEEPS.values() for _, name in s.points]
        + [name for s in REWARD_SWEEPS.values() for _, name in s.points] + ["tuned_etna"])),
    _NB5: ("tuned_etna", "tuned_alps"),
    _NB6: ("tuned_etna", "tuned_alps", "patrol_etna", "patrol_alps"),
    _NB7: (),  # the classical fleet strategies train nothing; the learned fleet is read from its records
}


def reward_law_experiments() -> dict[str, str]:
    """reward law label -> the patrol experiment trained under it (notebook 06)."""
    out = {}
    for i, (law, env) in enumerate(REWARD_LAWS.items()):
        out[law] = f"patrol_etna_reward_{i}" if env else "patrol_etna"
    return out


#: notebook -> the experiments it trains at its first seed only (06: the patrol agent under each
#: reward law; its own law is the patrol_etna of NOTEBOOK_EXPERIMENTS).
NOTEBOOK_FIRST_SEED_EXPERIMENTS: dict[str, tuple[str, ...]] = {
    # 04: the one-at-a-time sweeps (18 runs) at the first seed; the tuned DDQN (Figs. 5.29, 5.33)
    # at every seed. Five seeds of every sweep point would take about 75 more minutes at quick.
    _NB4: tuple(name for name in NOTEBOOK_EXPERIMENTS[_NB4] if name != "tuned_etna"),
    # 06: the patrol agent under each reward law, and the general agent (one quick run: 100 min).
    _NB6: (*(name for name in reward_law_experiments().values() if name not in NOTEBOOK_EXPERIMENTS[_NB6]),
           "general"),
}

#: The training seeds ``etnapatrol reproduce`` gives every notebook at a budget (``--seeds``
#: overrides): five at ``quick``, ``study`` and ``thesis``, so that each headline figure carries
#: a mean and a 95% interval over seeds (the experiments of :data:`NOTEBOOK_FIRST_SEED_EXPERIMENTS`
#: train the first :data:`FEW_SEEDS` of them); none at ``smoke`` (each notebook's own default,
#: one seed: a pipeline test).
STUDY_SEEDS: dict[str, tuple[int, ...]] = {"quick": (0, 1, 2, 3, 4), "study": (0, 1, 2, 3, 4),
                                           "thesis": (0, 1, 2, 3, 4)}
#: How many of the seeds the experiments of :data:`NOTEBOOK_FIRST_SEED_EXPERIMENTS` (04's sweep
#: points, 06's reward laws) train at a budget: three at ``study``, so that every sweep's trend
#: is a test over seeds (issue 18); one elsewhere.
FEW_SEEDS: dict[str, int] = {"study": 3}


def few_seeds(budget: Any, seeds: Sequence[int]) -> list[int]:
    """The seeds a :data:`NOTEBOOK_FIRST_SEED_EXPERIMENTS` experiment trains at ``budget``."""
    name = budget if isinstance(budget, str) else getattr(budget, "name", str(budget))
    return list(seeds)[:FEW_SEEDS.get(name, 1)]


def notebook_run_configs(notebook: str, budget: Any, seeds: Sequence[int]) -> dict[str, list[Any]]:
    """experiment name -> its RunConfigs (one per seed) for the runs a notebook trains."""
    check_notebook(notebook)
    out = {name: EXPERIMENTS[name].run_configs(budget, seeds) for name in NOTEBOOK_EXPERIMENTS[notebook]}
    for name in NOTEBOOK_FIRST_SEED_EXPERIMENTS.get(notebook, ()):
        out[name] = EXPERIMENTS[name].run_configs(budget, few_seeds(budget, seeds))
    return out


def eval_episodes(budget: Any, n_thesis: int = 20) -> int:
    """Evaluation episodes at a budget: the thesis' count (20, or 500 for Fig. 5.33) at ``quick``
    and ``thesis``; at most 8 at ``smoke`` (a test run)."""
    name = budget if isinstance(budget, str) else getattr(budget, "name", str(budget))
    return min(int(n_thesis), 8) if name == "smoke" else int(n_thesis)
