"""The study: which runs each notebook trains, the figure registry and the thesis' own numbers.

The notebooks under ``notebooks/`` hold no logic of their own; they call this module (and
:mod:`etnapatrol.plotting`) so that everything they do is reachable from a test.

- :data:`FIGURES` maps a figure id of the thesis (``"4.1"``, ``"4.3"`` to ``"4.6"``, ``"5.1"`` to
  ``"5.34"``, ``"table5.1"``, ``"table5.2"``, plus the ``"beyond.*"`` figures the thesis does not
  have) to a :class:`FigureSpec`: a stable file name, the notebook that makes it, the caption and
  the thesis' own reported value where it gives one.
- :data:`EXPERIMENTS` names every training run of the study (:class:`Experiment`, one
  :class:`~etnapatrol.training.RunConfig` per seed); :data:`NOTEBOOK_EXPERIMENTS` lists those each
  notebook needs, and :data:`SWEEPS` the one-parameter-at-a-time studies of thesis 5.4.
- :func:`setup` opens a :class:`StudyContext` (budget, seeds, folders, workers); its
  :meth:`StudyContext.publish` saves a figure under its registry name and appends it, with the
  thesis-vs-ours numbers, to ``results/records/<notebook>.json``, which
  :mod:`etnapatrol.reproduce` merges into ``results/manifest.json``.

Runs are shared between notebooks through the run cache (:func:`etnapatrol.training.train_many`):
the nominal DDQN of notebook 03 is the nominal point of every sweep of notebook 04, the tuned
DDQN on Etna of 04 is the Etna side of 05 and seed 0 of 06.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import json
import math
import os
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .metrics import LOWER_IS_BETTER

__all__ = [
    "BUDGET_AGENT_OVERRIDES",
    "BUDGET_NAMES",
    "EXPERIMENTS",
    "Experiment",
    "FIGURES",
    "FigureSpec",
    "MAP_PARAMETERS",
    "NOTEBOOKS",
    "NOTEBOOK_EXPERIMENTS",
    "REWARD_SWEEPS",
    "SWEEPS",
    "StudyContext",
    "Sweep",
    "THESIS_FIGURE_IDS",
    "best_test",
    "eval_episodes",
    "evaluate_baselines",
    "evaluate_runs",
    "figures_of",
    "gridmap_explorer",
    "gridmap_stages",
    "load_kept_policy",
    "merit_numbers",
    "pooled_summary",
    "preferred_directions",
    "read_records",
    "record_figure",
    "replay_episode",
    "setup",
    "train_sb3",
    "training_numbers",
]

#: The study notebooks, in the order ``etnapatrol reproduce`` runs them.
NOTEBOOKS: tuple[str, ...] = (
    "01_gridmap",
    "02_state_representations",
    "03_dqn_vs_ddqn",
    "04_hyperparameters",
    "05_alps_transfer",
    "06_beyond",
)

BUDGET_NAMES = ("smoke", "quick", "thesis")
#: Larger budgets rank higher: a figure made at a smaller budget never replaces one of a larger.
BUDGET_RANK = {"smoke": 0, "quick": 1, "thesis": 2}


# --------------------------------------------------------------------------------------------
# Figure registry
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FigureSpec:
    """One figure or table of the study.

    Attributes:
        id: the thesis' number (``"5.15"``, ``"table5.1"``) or ``"beyond.<name>"``.
        file: stable file name under ``results/figures/`` (a ``.png``) or, for a table, the stem
            of the ``.csv``/``.md``/``.png`` trio under ``results/tables/``.
        notebook: the notebook that makes it (a name of :data:`NOTEBOOKS`).
        caption: the thesis' caption (ours for a ``beyond`` figure).
        thesis_value: what the thesis reports beside it, in words, or None.
        thesis_numbers: the same as numbers (or short texts) keyed like our own numbers, so that
            the README can put them side by side.
    """

    id: str
    file: str
    notebook: str
    caption: str
    thesis_value: str | None = None
    thesis_numbers: Mapping[str, Any] = field(default_factory=dict)

    @property
    def is_table(self) -> bool:
        return self.file.startswith("table") or self.id.startswith("table")

    def relpath(self) -> str:
        """Path of the main file relative to the results folder (a table: its markdown file)."""
        return f"tables/{self.file}.md" if self.is_table else f"figures/{self.file}"

    def paths(self, results_dir: str | os.PathLike) -> list[Path]:
        """Every file the figure or table is written to."""
        root = Path(results_dir)
        if self.is_table:
            return [root / "tables" / f"{self.file}{ext}" for ext in (".csv", ".md", ".png")]
        return [root / "figures" / self.file]


def _fig(id, file, notebook, caption, thesis_value=None, **numbers) -> FigureSpec:
    return FigureSpec(id, file, notebook, caption, thesis_value, dict(numbers.pop("numbers", {})))


_NB1, _NB2, _NB3, _NB4, _NB5, _NB6 = NOTEBOOKS

_FIGURE_LIST: list[FigureSpec] = [
    # ---- chapter 4 and the maps (notebook 01) ----
    _fig("4.1", "fig4_1_gridmap.png", _NB1, "Gridmap for the scenario."),
    _fig("4.3", "fig4_3_etna_map.png", _NB1, "Map for Mount Etna."),
    _fig("4.4", "fig4_4_gridmap_pipeline_etna.png", _NB1, "Gridmap generation program interface."),
    _fig("4.5", "fig4_5_binary_vs_grid_etna.png", _NB1,
         "Comparison between initial binary map and its discretization.",
         "a grid of 15 x 16 cells of about 500 m", numbers={"grid (rows x cols)": "16 x 15"}),
    _fig("4.6", "fig4_6_relative_interest_heatmap.png", _NB1, "Heatmap representation for R matrix.",
         "high interest in blue, recently visited cells warm"),
    _fig("5.1", "fig5_1_homogeneous_interest_etna.png", _NB1,
         "Map of absolute importance in the problem of homogeneous coverage."),
    _fig("5.13", "fig5_13_interest_etna.png", _NB1,
         "Map of absolute importance in the problem of non-homogeneous coverage.",
         "higher interest near the crater and the infrastructure"),
    _fig("5.30", "fig5_30_alps_map.png", _NB1, "Map for Swiss Alps."),
    _fig("5.31", "fig5_31_gridmap_pipeline_alps.png", _NB1,
         "Gridmap generation program interface for Swiss Alps case."),
    _fig("5.32", "fig5_32_interest_alps.png", _NB1,
         "Map of absolute importance in non-homogeneous coverage of Swiss Alps.",
         "one area disconnected, joined by cells of minimal interest"),
    # ---- 5.1: state representations (notebook 02) ----
    _fig("5.2", "fig5_2_network_position.png", _NB2, "Neural network with agent position as input."),
    _fig("5.3", "fig5_3_training_position.png", _NB2, "Results training with s as position.",
         "reward peak below 0, at most about 55 new cells; mean coverage of 20 games below 40%",
         numbers={"position: max reward": "< 0", "position: max cells visited": 55,
                  "position: kappa (mean)": "< 0.40"}),
    _fig("5.4", "fig5_4_preferred_directions.png", _NB2, "Map of preferred directions resulting from training.",
         "a vector map of closed loops with little inclination to explore"),
    _fig("5.5", "fig5_5_best_test_position.png", _NB2,
         "Result of best found test with 300 moves using training 1: (a) visited cells in gray, "
         "(b) the matrix R as an interpolated heat map."),
    _fig("5.6", "fig5_6_rgb_state.png", _NB2, "RGB image of the state considering the R matrix."),
    _fig("5.7", "fig5_7_network_rgb.png", _NB2,
         "Convolutional neural network with RGB image of the scenario as input."),
    _fig("5.8", "fig5_8_training_rgb.png", _NB2, "Results training with s as complete RGB.",
         "maximum reward 64; mean coverage of 20 games 62%",
         numbers={"rgb: max reward": 64, "rgb: kappa (mean)": 0.62}),
    _fig("5.9", "fig5_9_best_test_rgb.png", _NB2,
         "Result of best found test with 300 moves using training 2: (a) the RGB input, "
         "(b) visited cells in gray, (c) the matrix R as an interpolated heat map.",
         "80% of the area visited", numbers={"rgb: best test kappa": 0.80}),
    _fig("5.10", "fig5_10_position_vs_rgb_training.png", _NB2,
         "Comparison of training results with s as position and s as complete RGB.",
         "similar learning outcome; the RGB state covers more uniformly"),
    _fig("5.11", "fig5_11_position_vs_rgb_coverage.png", _NB2,
         "Coverage comparison for the 2 possible inputs to DQN algorithm with 300 moves patrolling.",
         "RGB covers more and more uniformly"),
    _fig("5.12", "fig5_12_position_vs_rgb_merit.png", _NB2,
         "Figures of merit comparison for the 2 possible inputs to DQN algorithm with 300 moves patrolling.",
         "RGB better in kappa and T_eff"),
    # ---- 5.2-5.3: DQN vs DDQN (notebook 03) ----
    _fig("5.14", "fig5_14_dqn_interest_training.png", _NB3, "Training results for DQN in non-homogeneous case.",
         "unstable training and catastrophic forgetting"),
    _fig("5.15", "fig5_15_dqn_vs_ddqn_training.png", _NB3,
         "Comparison for training results between DQN and DDQN algorithms.",
         "DDQN reward about 700 at the end, improving more or less monotonically; DQN forgets after "
         "episode 500 (700 is more than 300 moves x r_max = 1 can give under the reward law of 4.2.1, "
         "so the thesis' reward scale must differ from its text)",
         numbers={"DDQN: final filtered reward": "~700"}),
    _fig("5.16", "fig5_16_best_test_ddqn.png", _NB3,
         "Result of best found test with 300 moves using training 3: (a) the RGB input, (b) visited "
         "cells in gray, (c) the matrix R as an interpolated heat map."),
    _fig("5.17", "fig5_17_dqn_vs_ddqn_heatmaps.png", _NB3,
         "Comparison of heat maps obtained using DQN (a) and DDQN (b) algorithms.",
         "cells of higher interest visited more often"),
    _fig("5.18", "fig5_18_dqn_vs_ddqn_merit.png", _NB3,
         "Figures of merit comparison for DQN and DDQN algorithms with 300 moves patrolling.",
         "DDQN: kappa up to 91%, T_eff down to 73 moves",
         numbers={"DDQN: kappa (max)": 0.91, "DDQN: T_eff (min)": 73}),
    # ---- 5.4: hyperparameters (notebook 04) ----
    _fig("5.19", "fig5_19_batch_size_training.png", _NB4, "Training results for various batch sizes."),
    _fig("5.20", "fig5_20_batch_size_coverage.png", _NB4, "Mean coverage of 20 episodes for various batch sizes.",
         "a larger batch does not necessarily learn better"),
    _fig("5.21", "fig5_21_learning_rate_training.png", _NB4, "Training results for various learning rates.",
         "1e-1 makes the training unstable"),
    _fig("5.22", "fig5_22_learning_rate_coverage.png", _NB4,
         "Mean coverage of 20 episodes for various learning rates.",
         "keep the learning rate below the nominal 1e-3"),
    _fig("5.23", "fig5_23_epsilon_decay_training.png", _NB4, "Training results for various epsilon-decays."),
    _fig("5.24", "fig5_24_epsilon_decay_coverage.png", _NB4, "Mean coverage of 20 episodes for various epsilon-decays.",
         "a larger epsilon-decay than nominal improves speed and performance"),
    _fig("5.25", "fig5_25_network_sizes.png", _NB4, "Neural network structure and size (F, L1, L2)."),
    _fig("5.26", "fig5_26_network_size_training.png", _NB4, "Training results for various neural network sizes.",
         "smaller networks are unstable; larger ones no better"),
    _fig("5.27", "fig5_27_network_size_coverage.png", _NB4,
         "Mean coverage of 20 episodes for various neural network sizes.", "the nominal size is adequate"),
    _fig("5.28", "fig5_28_network_size_heatmaps.png", _NB4,
         "Comparison of heat maps obtained using DDQN with various neural network sizes."),
    _fig("5.29", "fig5_29_tuned_heatmap.png", _NB4,
         "Heat map obtained using DDQN algorithm with close to optimal hyperparameters.",
         "kappa = 90%, T_eff = 83 moves", numbers={"tuned: best test kappa": 0.90, "tuned: best test T_eff": 83}),
    _fig("table5.1", "table5_1_network_sizes", _NB4, "Trained neural network sizes.",
         "x2: 16/2048/2048, x1: 8/1024/1024, x0.5: 4/512/512, x0.25: 2/256/256, x0.1: 1/128/128"),
    _fig("table5.2", "table5_2_tuned_hyperparameters", _NB4, "Tuned hyperparameters.",
         "memory 1000, batch 32, learning rate 1e-4, epsilon-decay 2e-3, gamma 0.99"),
    _fig("beyond.reward_training", "fig_beyond_reward_parameters_training.png", _NB4,
         "Beyond the thesis: training results for various reward parameters (C_illegal, r_max, r_min).",
         "named critical (4.2.1) but never varied"),
    _fig("beyond.reward_merit", "fig_beyond_reward_parameters_merit.png", _NB4,
         "Beyond the thesis: figures of merit for various reward parameters."),
    # ---- 5.5: the Alps (notebook 05) ----
    _fig("5.33", "fig5_33_etna_vs_alps_merit.png", _NB5,
         "Figures of merit comparison for DDQN algorithm applied to Mount Etna and Swiss Alps scenarios.",
         "500 episodes each: kappa 82% on Etna, 80% on the Alps; T_eff 15% higher on the Alps",
         numbers={"Etna: kappa (mean)": 0.82, "Alps: kappa (mean)": 0.80, "Alps / Etna T_eff": 1.15}),
    _fig("5.34", "fig5_34_best_test_alps.png", _NB5,
         "Result of best found test with 300 moves for Swiss Alps scenario: (a) the RGB input, (b) "
         "visited cells in gray, (c) the matrix R as an interpolated heat map.",
         "best kappa 85%", numbers={"Alps: kappa (max)": 0.85}),
    # ---- beyond the thesis (notebook 06) ----
    _fig("beyond.baselines", "fig_beyond_drl_vs_baselines.png", _NB6,
         "Beyond the thesis: the tuned DDQN and the patrol agent against classical patrol policies on "
         "Etna and the Alps: kappa, T_eff and the stuck-proof weighted idleness, 95% intervals over "
         "seeds and episodes."),
    _fig("beyond.stuck", "table_beyond_stuck_drone", _NB6,
         "Beyond the thesis: what the thesis' T_eff hides. Per policy, the stuck-proof measures: "
         "weighted idleness, share of reversals, longest loop on two cells, stuck moves.",
         "T_eff only (it is 0 for a drone that never leaves its start cell)"),
    _fig("beyond.blind_row", "fig_beyond_blind_row.png", _NB6,
         "Beyond the thesis: how much each row of the Etna grid can move the Q-values of the thesis' "
         "network (5x5, stride 2, no padding) and of the same network padded by 2.",
         "not reported: its network never sees row 15"),
    _fig("beyond.rewards", "table_beyond_reward_laws", _NB6,
         "Beyond the thesis: the reward laws side by side (thesis gradient, first visit = r_max, the "
         "ancestor's scale, the relevance collected), with the classical policies (greedy is greedy "
         "on each law) and the patrol agent trained under each."),
    _fig("beyond.cost", "table_beyond_training_cost", _NB6,
         "Beyond the thesis: what each policy costs to obtain and what it achieves."),
    _fig("beyond.sb3_training", "fig_beyond_sb3_training.png", _NB6,
         "Beyond the thesis (its future work): PPO and A2C of Stable-Baselines3 on the same environment."),
    _fig("beyond.sb3_merit", "fig_beyond_sb3_merit.png", _NB6,
         "Beyond the thesis: figures of merit of DDQN, PPO and A2C on Etna."),
]

#: figure id -> :class:`FigureSpec`, in the thesis' order.
FIGURES: dict[str, FigureSpec] = {f.id: f for f in _FIGURE_LIST}

#: The figures and tables of the thesis the study must cover (SPEC §6).
THESIS_FIGURE_IDS: tuple[str, ...] = (
    ("4.1", "4.3", "4.4", "4.5", "4.6") + tuple(f"5.{i}" for i in range(1, 35)) + ("table5.1", "table5.2"))


def figures_of(notebook: str) -> list[FigureSpec]:
    """The figures a notebook makes, in registry order."""
    _check_notebook(notebook)
    return [f for f in FIGURES.values() if f.notebook == notebook]


def _check_notebook(notebook: str) -> str:
    if notebook not in NOTEBOOKS:
        raise ValueError(f"unknown notebook {notebook!r}; the study notebooks are {', '.join(NOTEBOOKS)}")
    return notebook


def _figure(fig_id: str) -> FigureSpec:
    try:
        return FIGURES[fig_id]
    except KeyError:
        import difflib

        close = difflib.get_close_matches(fig_id, list(FIGURES), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise KeyError(f"unknown figure id {fig_id!r}{hint} (see etnapatrol.study.FIGURES)") from None


# --------------------------------------------------------------------------------------------
# Experiments
# --------------------------------------------------------------------------------------------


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
        from .training import RunConfig, get_budget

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
]
#: Beyond the thesis: the patrol agent trained under each reward law (notebook 06, first seed).
REWARD_LAWS: dict[str, dict[str, Any]] = {
    "thesis (gradient)": {"reward": "gradient", "r_min": -0.5},
    "first visit = r_max": {"reward": "gradient", "r_min": -0.5, "first_visit_reward": "max"},
    "ancestor scale": {"preset": "ancestor", "reward": "gradient", "r_min": -6.0},
    "relevance R(p') (patrol)": {},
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
}


def evaluate_reward_law_agents(runs: Mapping[str, Sequence[Any]], n_episodes: int) -> dict[str, list[Any]]:
    """reward law -> the evaluations of the patrol agent trained under it."""
    return {law: evaluate_runs(runs[name], n_episodes) for law, name in reward_law_experiments().items()}


def reward_law_experiments() -> dict[str, str]:
    """reward law label -> the patrol experiment trained under it (notebook 06)."""
    out = {}
    for i, (law, env) in enumerate(REWARD_LAWS.items()):
        out[law] = f"patrol_etna_reward_{i}" if env else "patrol_etna"
    return out


#: notebook -> the experiments it trains at its first seed only (06: the patrol agent under each
#: reward law; its own law is the patrol_etna of NOTEBOOK_EXPERIMENTS).
NOTEBOOK_FIRST_SEED_EXPERIMENTS: dict[str, tuple[str, ...]] = {
    _NB6: tuple(name for name in reward_law_experiments().values() if name not in NOTEBOOK_EXPERIMENTS[_NB6]),
}


def notebook_run_configs(notebook: str, budget: Any, seeds: Sequence[int]) -> dict[str, list[Any]]:
    """experiment name -> its RunConfigs (one per seed) for the runs a notebook trains."""
    _check_notebook(notebook)
    out = {name: EXPERIMENTS[name].run_configs(budget, seeds) for name in NOTEBOOK_EXPERIMENTS[notebook]}
    for name in NOTEBOOK_FIRST_SEED_EXPERIMENTS.get(notebook, ()):
        out[name] = EXPERIMENTS[name].run_configs(budget, list(seeds)[:1])
    return out


def eval_episodes(budget: Any, n_thesis: int = 20) -> int:
    """Evaluation episodes at a budget: the thesis' count (20, or 500 for Fig. 5.33) at ``quick``
    and ``thesis``; at most 8 at ``smoke`` (a test run)."""
    name = budget if isinstance(budget, str) else getattr(budget, "name", str(budget))
    return min(int(n_thesis), 8) if name == "smoke" else int(n_thesis)


# --------------------------------------------------------------------------------------------
# Running and evaluating
# --------------------------------------------------------------------------------------------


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
    """The run cache shared by all notebooks (:mod:`etnapatrol.training`)."""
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
        names = NOTEBOOK_EXPERIMENTS[self.notebook] if names is None else tuple(names)
        seeds = self.seeds if seeds is None else tuple(seeds)
        unknown = [n for n in names if n not in EXPERIMENTS]
        if unknown:
            raise KeyError(f"unknown experiments {unknown}; see etnapatrol.study.EXPERIMENTS")
        return {n: self._experiment(n).run_configs(self.budget, seeds) for n in names}

    def _experiment(self, name: str) -> Experiment:
        """The experiment, on the user's map where it trains on the map the ``map`` parameter replaces."""
        experiment = EXPERIMENTS[name]
        if self.map is not None and experiment.map == MAP_PARAMETERS.get(self.notebook):
            return dataclasses.replace(experiment, map=str(self.map))
        return experiment

    def train(self, names: Iterable[str] | None = None, seeds: Sequence[int] | None = None) -> dict[str, list[Any]]:
        """Train (or fetch from the run cache) the runs of ``names`` (default: the notebook's),
        all in one :func:`~etnapatrol.training.train_many` call so that ``workers`` processes
        share them; returns experiment name -> list of Runs (one per seed)."""
        from .training import train_many

        configs = self.run_configs(names, seeds)
        flat = [c for cs in configs.values() for c in cs]
        # A finished run never resumes: its checkpoint (the largest file of the folder) goes.
        runs = train_many(flat, self.runs_dir, workers=self.workers, progress=self.progress,
                          device=None if self.device == "cpu" else self.device, keep_checkpoint=False)
        out: dict[str, list[Any]] = {}
        i = 0
        for name, cs in configs.items():
            out[name] = runs[i:i + len(cs)]
            i += len(cs)
        return out

    def publish(self, fig_id: str, figure: Any = None, *, ours: Mapping[str, Any] | None = None,
                note: str | None = None, table: Any = None, seeds: Sequence[int] | None = None) -> "Published":
        """Save ``figure`` (a matplotlib Figure) or ``table`` (a :class:`~etnapatrol.plotting.Table`)
        under the registry name of ``fig_id``, record it with ``ours`` beside the thesis' numbers,
        and return an object that shows both in Jupyter."""
        spec = _figure(fig_id)
        if spec.notebook != self.notebook:
            raise ValueError(f"figure {fig_id} belongs to notebook {spec.notebook}, not {self.notebook}")
        from . import plotting

        if (table is None) if spec.is_table else (figure is None):
            raise ValueError(f"{fig_id} is a {'table: pass table=plotting.Table(...)' if spec.is_table else 'figure: pass the matplotlib Figure'}")
        note = _override_note(fig_id, self.budget, note)
        root = self.output_dir
        kept = read_records(root, spec.notebook).get(fig_id)
        if kept is not None and BUDGET_RANK.get(kept.get("budget"), 1) > BUDGET_RANK.get(self.budget, 1):
            # Never overwrite a result of a larger budget (a notebook run as it is in JupyterLab
            # is at the smoke budget): this one goes to the git-ignored scratch folder.
            note = (f"{note + ' ' if note else ''}Kept the {kept['budget']}-budget result in "
                    f"{_shown_path(root / spec.relpath(), self.results_dir)}; the {self.budget}-budget one "
                    f"shown here went to the scratch file named above.")
            root = root / "executed" / f"scratch-{self.budget}"
        if spec.is_table:
            plotting.write_table(table, root / "tables" / spec.file)
            image = root / "tables" / f"{spec.file}.png"
        else:
            image = plotting.save_figure(figure, root / "figures" / spec.file)
        entry = record_figure(fig_id, root, ours=ours, budget=self.budget,
                              seeds=list(self.seeds if seeds is None else seeds), note=note)
        return Published(spec, entry, image, table, self.results_dir)

    def keep_weights(self, name: str, runs: Sequence[Any], which: str = "best") -> list[Path]:
        """Save the greedy network of a headline setting's runs (the ``best``-reward weights, as
        the thesis keeps) to ``results/weights/`` (a few MB, committed with the results) and list
        them in ``records/<notebook>.weights.json``; :func:`load_kept_policy` reads one back."""
        import torch

        root = self.output_dir
        listing_path = root / "records" / f"{self.notebook}.weights.json"
        listing = json.loads(listing_path.read_text(encoding="utf-8")) if listing_path.exists() else {}
        if any(w["experiment"] == name and BUDGET_RANK.get(w["budget"], 1) > BUDGET_RANK.get(self.budget, 1)
               for w in listing.values()):  # keep the larger budget's weights (see publish)
            root = root / "executed" / f"scratch-{self.budget}"
            listing_path = root / "records" / f"{self.notebook}.weights.json"
            listing = json.loads(listing_path.read_text(encoding="utf-8")) if listing_path.exists() else {}
        folder = root / "weights"
        folder.mkdir(parents=True, exist_ok=True)
        listing_path.parent.mkdir(parents=True, exist_ok=True)
        out = []
        for run in runs:
            agent = run.load_agent(which)
            target = folder / f"{name}-{self.budget}-seed{run.config.seed}-{which}.pt"
            payload = {"format": KEPT_POLICY_FORMAT, "experiment": name, "run": run.hash, "weights": which,
                       "run_config": run.config.to_dict(),
                       "state_dict": {k: v.detach().cpu() for k, v in agent.q_net.state_dict().items()}}
            tmp = target.with_suffix(".pt.tmp")
            torch.save(payload, tmp)
            os.replace(tmp, target)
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
        spec = _figure(fig_id)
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


def load_kept_policy(path: str | os.PathLike) -> Any:
    """The greedy policy saved by :meth:`StudyContext.keep_weights` (``results/weights/*.pt``),
    with the env it was trained on: returns ``(policy, env)``."""
    import torch

    from .agent import DQNAgent
    from .training import RunConfig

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
    return policy, env


def setup(notebook: str, *, budget: str = "smoke", seeds: Sequence[int] = (0,),
          results_dir: str | os.PathLike = "../results", runs_dir: str | os.PathLike | None = None,
          workers: int = 1, device: str = "cpu", base_dir: str | os.PathLike | None = None,
          progress: bool = False, map: str | os.PathLike | None = None) -> StudyContext:  # noqa: A002
    """Open a notebook's :class:`StudyContext` from its parameters (checked here, once).

    ``results_dir`` and ``runs_dir`` may be relative to ``base_dir`` (default: the working
    directory, which is ``notebooks/`` under JupyterLab and papermill); ``runs_dir`` defaults to
    ``<results_dir>/../runs``. Sets one torch thread per worker process. ``progress`` shows one
    bar per training cell. ``map`` (notebooks of :data:`MAP_PARAMETERS` only) is a map name or
    folder in place of the thesis' map; the thesis' own map gives None (the study as committed).
    """
    from .training import get_budget

    _check_notebook(notebook)
    budget_name = get_budget(budget).name if not isinstance(budget, str) else budget
    get_budget(budget_name)  # a clear error for an unknown budget
    if isinstance(seeds, (int, np.integer)):
        seeds = (int(seeds),)
    seeds = tuple(int(s) for s in seeds)
    if not seeds or any(s < 0 for s in seeds):
        raise ValueError(f"seeds must be a non-empty list of integers >= 0, got {seeds!r}")
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    results = _resolve_dir(results_dir, base_dir)
    runs = _resolve_dir(runs_dir, base_dir) if runs_dir else results.parent / "runs"
    for d in (results / "figures", results / "tables", results / "records", runs):
        d.mkdir(parents=True, exist_ok=True)
    user_map = _user_map(notebook, map, base_dir)
    _set_torch_threads(1)
    return StudyContext(notebook, budget_name, seeds, results, runs, int(workers), str(device), bool(progress),
                        user_map)


def _user_map(notebook: str, map_value: Any, base_dir: Any) -> str | None:
    """The ``map`` parameter checked: None for the thesis' map, else the map's name or its
    folder made absolute (papermill runs the kernel in ``notebooks/``)."""
    default = MAP_PARAMETERS.get(notebook)
    if map_value is None or str(map_value) == default:
        return None
    if default is None:
        raise ValueError(f"notebook {notebook} has no map parameter (its experiments need the thesis' maps); "
                         f"the notebooks with one are {', '.join(MAP_PARAMETERS)}")
    from .maps import load_map

    candidate = _resolve_dir(map_value, base_dir)
    value = str(candidate) if candidate.is_dir() else str(map_value)
    load_map(value)  # the map module's own one-line error for a missing or broken map
    return value


def _override_note(fig_id: str, budget: str, note: str | None) -> str | None:
    """``note``, plus a sentence when the budget itself sets the parameter a sweep figure varies
    (``smoke`` trains every run at batch 16: the batch-size curves are then one run)."""
    from .training import get_budget

    overrides = dict(get_budget(budget).agent_overrides)
    for sweep in SWEEPS.values():
        if fig_id in (sweep.training_figure, sweep.merit_figure) and sweep.parameter in overrides:
            extra = (f"At the {budget} budget every run trains at {sweep.parameter} = "
                     f"{overrides[sweep.parameter]} (the budget's override), so every point of this "
                     f"sweep is the same run.")
            return f"{note} {extra}" if note else extra
    return note


def _shown_path(path: Path, results_dir: Path) -> str:
    """A written file as a caption names it: relative to the results folder's parent (so it
    reads ``results/figures/...``), or absolute when outside it."""
    try:
        return str(Path(path).resolve().relative_to(Path(results_dir).resolve().parent))
    except ValueError:
        return str(path)


def evaluate_runs(runs: Sequence[Any], n_episodes: int = 20, *, seed: int = 0, which: str = "best",
                  masked: bool = False, label: str | None = None,
                  env_overrides: Mapping[str, Any] | None = None) -> list[Any]:
    """Evaluate each run's kept weights (``best``: the thesis' best-reward episode) over
    ``n_episodes`` seeded episodes (SPEC §3); one EvaluationResult per run, named ``label``."""
    from .evaluation import evaluate_policy

    results = []
    for run in runs:
        env = run.make_env(**dict(env_overrides or {}))
        policy = run.load_agent(which, env=env).policy(which)
        if label is not None:
            policy.name = label
        results.append(evaluate_policy(policy, env, n_episodes=n_episodes, seed=seed, masked=masked))
    return results


def pooled_summary(results: Sequence[Any], metric: str) -> dict[str, float]:
    """mean, std and 95% bootstrap interval of ``metric`` over all episodes of several results
    (several seeds of one setting), with ``seed_means`` and the interval over seed means."""
    from .evaluation import confidence_interval, summarize

    values = np.concatenate([np.asarray(r.metrics[metric], dtype=float) for r in results])
    out = dict(summarize(values))
    seed_means = np.array([np.nanmean(r.metrics[metric]) for r in results])
    out["n_seeds"] = len(results)
    out["seed_ci_low"], out["seed_ci_high"] = confidence_interval(seed_means)
    return out


def merit_numbers(results: Mapping[str, Sequence[Any] | Any], metrics: Sequence[str] = ("kappa", "t_eff")
                  ) -> dict[str, Any]:
    """Our numbers for a figures-of-merit figure: for each label and metric, the mean with its
    95% interval, and the best episode (max kappa, min T_eff), keyed like the registry's
    ``thesis_numbers`` (``"DDQN: kappa (max)"``)."""
    out: dict[str, Any] = {}
    for label, res in results.items():
        res = list(res) if isinstance(res, (list, tuple)) else [res]
        for m in metrics:
            s = pooled_summary(res, m)
            values = np.concatenate([r.metrics[m] for r in res])
            name = "T_eff" if m == "t_eff" else m
            out[f"{label}: {name} (mean)"] = round(s["mean"], 4)
            out[f"{label}: {name} (95% CI)"] = [round(s["ci_low"], 4), round(s["ci_high"], 4)]
            if len(res) > 1:
                out[f"{label}: {name} (95% CI over {len(res)} seeds)"] = [round(s["seed_ci_low"], 4),
                                                                         round(s["seed_ci_high"], 4)]
            lower = m in LOWER_IS_BETTER
            best = np.nanmin(values) if lower else np.nanmax(values)
            out[f"{label}: {name} ({'min' if lower else 'max'})"] = round(float(best), 4)
    return out


def training_numbers(label: str, runs: Sequence[Any]) -> dict[str, Any]:
    """Our numbers for a training figure: max reward, max and final filtered reward (factor 0.95)
    and the most cells visited in one training episode, over seeds (mean of the per-seed values)."""
    rewards, filt_max, filt_final, cells = [], [], [], []
    for run in runs:
        ep = run.episodes
        rewards.append(np.nanmax(ep["reward"]))
        filt_max.append(np.nanmax(ep["filtered_reward"]))
        filt_final.append(ep["filtered_reward"][-1])
        n_cells = int(run.make_env().patrol_map.metric_mask.sum())
        cells.append(np.nanmax(ep["coverage"]) * n_cells)
    return {f"{label}: max reward": round(float(np.mean(rewards)), 2),
            f"{label}: max filtered reward": round(float(np.mean(filt_max)), 2),
            f"{label}: final filtered reward": round(float(np.mean(filt_final)), 2),
            f"{label}: max cells visited": round(float(np.mean(cells)), 1),
            f"{label}: episodes": int(len(runs[0].episodes["reward"])) if runs else 0}


@dataclass
class EpisodeReplay:
    """One greedy episode flown again: its last observation, visits, R and metrics."""

    seed: int
    final_obs: np.ndarray
    visit_counts: np.ndarray
    relative_interest: np.ndarray
    agent_cell: tuple[int, int]
    metrics: dict[str, float]
    rgb: np.ndarray
    """The thesis' RGB state (3, H, W) at the end of the episode, whatever the policy observed."""


def replay_episode(policy: Any, env: Any, seed: int, masked: bool = False) -> EpisodeReplay:
    """Fly one episode from ``env.reset(seed=seed)`` with ``policy`` (as evaluation does)."""
    obs, _ = env.reset(seed=seed)
    policy.reset(env)
    done = False
    while not done:
        mask = env.action_masks() if masked else None
        obs, _, terminated, truncated, _ = env.step(policy.act(obs, env, action_mask=mask))
        done = terminated or truncated
    if env.obs_kind == "rgb":
        rgb = np.asarray(obs)
    else:  # the RGB state the thesis draws, from the same dynamics
        buffer = np.zeros((1, 3, *env.patrol_map.shape), dtype=np.float32)
        env.dynamics.observe("rgb", buffer)
        rgb = buffer[0]
    return EpisodeReplay(seed=seed, final_obs=np.asarray(obs), visit_counts=env.visit_counts().copy(),
                         relative_interest=env.relative_interest().copy(), agent_cell=env.agent_cell,
                         metrics=env.episode_metrics().as_dict(), rgb=rgb)


def best_test(run: Any, result: Any, metric: str = "kappa", which: str = "best") -> EpisodeReplay:
    """The best test episode of an evaluation (thesis: "best found test"), flown again."""
    i = result.best_episode(metric)
    env = run.make_env()
    policy = run.load_agent(which, env=env).policy(which)
    return replay_episode(policy, env, seed=result.seed + i, masked=result.masked)


def preferred_directions(policy: Any, patrol_map: Any) -> np.ndarray:
    """Greedy action at every flyable cell of a position-observation policy (Fig. 5.4), (H, W)
    int with -1 outside the area; the observation is (row/(H-1), col/(W-1)) (SPEC §2)."""
    h, w = patrol_map.shape
    cells = np.argwhere(patrol_map.grid)
    obs = np.stack([cells[:, 0] / max(h - 1, 1), cells[:, 1] / max(w - 1, 1)], axis=1).astype(np.float32)
    actions, _ = policy.predict(obs, deterministic=True)
    out = np.full((h, w), -1, dtype=np.int64)
    out[cells[:, 0], cells[:, 1]] = np.asarray(actions).reshape(-1)
    return out


# --------------------------------------------------------------------------------------------
# Records: what each notebook made, merged into results/manifest.json by etnapatrol.reproduce
# --------------------------------------------------------------------------------------------


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def records_path(results_dir: str | os.PathLike, notebook: str) -> Path:
    return Path(results_dir) / "records" / f"{_check_notebook(notebook)}.json"


def read_records(results_dir: str | os.PathLike, notebook: str | None = None) -> dict[str, dict]:
    """figure id -> record, of one notebook or of all."""
    out: dict[str, dict] = {}
    for nb in ([notebook] if notebook else NOTEBOOKS):
        path = records_path(results_dir, nb)
        if path.exists():
            out.update(json.loads(path.read_text(encoding="utf-8")))
    return out


def record_figure(fig_id: str, results_dir: str | os.PathLike, *, ours: Mapping[str, Any] | None = None,
                  budget: str, seeds: Sequence[int], note: str | None = None) -> dict[str, Any]:
    """Add (or replace) figure ``fig_id`` in ``<results_dir>/records/<notebook>.json``, with its
    file, the thesis' value and ours; returns the record."""
    spec = _figure(fig_id)
    files = [str(p.relative_to(Path(results_dir))) for p in spec.paths(results_dir)]
    entry = {
        "id": spec.id,
        "file": spec.relpath(),
        "files": files,
        "notebook": spec.notebook,
        "caption": spec.caption,
        "budget": budget,
        "seeds": [int(s) for s in seeds],
        "thesis_value": spec.thesis_value,
        "thesis": _jsonable(dict(spec.thesis_numbers)),
        "ours": _jsonable(dict(ours or {})),
        "note": note,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    path = records_path(results_dir, spec.notebook)
    path.parent.mkdir(parents=True, exist_ok=True)
    records = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}
    records[spec.id] = entry
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(records, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return entry


def anchor_rows(entry: Mapping[str, Any], metrics: Sequence[str] = ("kappa", "T_eff", "weighted_idleness")
                ) -> list[tuple[str, list[str]]]:
    """Rows of the results README's "against the classical anchor" table from the record of
    ``beyond.baselines``: ("<policy>, <map>", [mean [95% CI] per metric])."""
    ours = entry.get("ours") or {}
    labels = list(dict.fromkeys(k.split(": ", 1)[0] for k in ours))
    rows = []
    for label in labels:
        cells = []
        for m in metrics:
            mean, ci = ours.get(f"{label}: {m} (mean)"), ours.get(f"{label}: {m} (95% CI)")
            digits = 3 if m == "kappa" else 1
            cells.append("" if mean is None else f"{mean:.{digits}f}" + (
                f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci else ""))
        rows.append((label, cells))
    return rows


def anchor_sentences(entry: Mapping[str, Any], agents: Sequence[str] = ("tuned DDQN", "patrol DDQN")) -> str:
    """One sentence per agent and map from the record of ``beyond.baselines``: the agent against
    the best classical policy on each figure (kappa: highest; T_eff and the weighted idleness:
    lowest among the policies that cover the whole area), so that a T_eff won by not covering
    the area is read as such."""
    ours = entry.get("ours") or {}

    def mean(label: str, metric: str) -> float | None:
        return ours.get(f"{label}: {metric} (mean)")

    labels = list(dict.fromkeys(k.split(": ", 1)[0] for k in ours))
    sentences = []
    for label in labels:
        agent, _, map_name = label.rpartition(", ")
        if agent not in agents:
            continue
        classical = [c for c in labels if c.endswith(f", {map_name}") and c.rpartition(", ")[0] not in agents]
        covering = [c for c in classical if (mean(c, "kappa") or 0) >= 0.95]
        parts = []
        for metric, name, pool, better in (("kappa", "kappa", classical, max),
                                           ("T_eff", "T_eff", covering, min),
                                           ("weighted_idleness", "weighted idleness", covering, min)):
            values = {c: mean(c, metric) for c in pool if mean(c, metric) is not None}
            mine = mean(label, metric)
            if not values or mine is None:
                continue
            best = better(values, key=values.get)
            digits = 3 if metric == "kappa" else 1
            verdict = "beats it" if better(mine, values[best]) == mine and mine != values[best] else "does not beat it"
            if metric == "T_eff" and verdict == "beats it" and (mean(label, "kappa") or 0) < 0.95:
                verdict = (f"lower, but at kappa {mean(label, 'kappa'):.2f}: T_eff averages over the visited "
                           "cells only, so this is no win")
            parts.append(f"{name} {mine:.{digits}f} against {values[best]:.{digits}f} ({best.rpartition(', ')[0]}): "
                         f"{verdict}")
        if parts:
            sentences.append(f"{map_name}, {agent}: " + "; ".join(parts) + ".")
    return " ".join(sentences)


def format_value(value: Any) -> str:
    """A number as the README shows it: shares as percentages when in (0, 1], else 3 significant digits."""
    if value is None:
        return "-"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    if isinstance(value, int):
        return str(value)
    return f"{value:.4g}"


def comparison_rows(entry: Mapping[str, Any]) -> list[tuple[str, str, str]]:
    """(quantity, thesis, ours) rows of a record: the thesis' keys first, then our other numbers."""
    thesis = dict(entry.get("thesis") or {})
    ours = dict(entry.get("ours") or {})
    rows = [(k, format_value(v), format_value(ours.get(k))) for k, v in thesis.items()]
    rows += [(k, "", format_value(v)) for k, v in ours.items() if k not in thesis]
    return rows


def comparison_markdown(entry: Mapping[str, Any]) -> str:
    """The thesis-vs-ours comparison of one record, as markdown."""
    lines = [f"**Fig. {entry['id']}** ({entry['budget']} budget, seeds {entry['seeds']}). "
             f"Thesis: {entry.get('thesis_value') or 'no number given'}."]
    rows = comparison_rows(entry)
    if rows:
        lines += ["", "| quantity | thesis | ours |", "|---|---|---|"]
        lines += [f"| {q} | {t} | {o} |" for q, t, o in rows]
    if entry.get("note"):
        lines += ["", str(entry["note"])]
    return "\n".join(lines)


@dataclass
class Published:
    """A saved figure or table with its record; shows the image and the comparison in Jupyter."""

    spec: FigureSpec
    entry: dict[str, Any]
    image: Path
    table: Any = None
    results_dir: Path | None = None
    """The context's results folder: the caption names ``image`` relative to its parent."""

    @property
    def shown_file(self) -> str:
        """The file the figure on screen was read from (``results/figures/...``, or the scratch
        or map folder it went to), as the caption names it."""
        if self.results_dir is None:
            return str(self.image)
        return _shown_path(self.image, self.results_dir)

    @property
    def budget_text(self) -> str:
        """The budget the figure stands at, with its size (``smoke (4 episodes x 30 moves, ...)``)."""
        from .training import get_budget

        name = self.entry.get("budget")
        try:
            return str(get_budget(name))
        except ValueError:
            return str(name)

    def markdown(self) -> str:
        return (f"**{_title_of(self.spec.id)}** · {self.spec.caption} File: `{self.shown_file}`, budget "
                f"**{self.budget_text}**, seeds {self.entry['seeds']}.\n\n" + comparison_markdown(self.entry))

    def _repr_markdown_(self) -> str:  # a fallback where HTML is not shown
        return self.markdown()

    def _repr_html_(self) -> str:
        parts = [f"<p><b>{html.escape(_title_of(self.spec.id))} · {html.escape(self.spec.caption)}</b><br/>"
                 f"File: <code>{html.escape(self.shown_file)}</code> · budget "
                 f"<b>{html.escape(self.budget_text)}</b>, seeds {html.escape(str(self.entry['seeds']))}</p>"]
        if self.image.exists():
            data = base64.b64encode(self.image.read_bytes()).decode("ascii")
            parts.append(f'<img src="data:image/png;base64,{data}" style="max-width:100%"/>')
        rows = comparison_rows(self.entry)
        parts.append(f"<p>Thesis: {html.escape(str(self.entry.get('thesis_value') or 'no number given'))}. "
                     f"Ours at the <b>{html.escape(self.entry['budget'])}</b> budget, seeds "
                     f"{self.entry['seeds']}:</p>")
        if rows:
            body = "".join(f"<tr><td>{html.escape(q)}</td><td>{html.escape(t)}</td><td>{html.escape(o)}</td></tr>"
                           for q, t, o in rows)
            parts.append(f"<table><tr><th>quantity</th><th>thesis</th><th>ours</th></tr>{body}</table>")
        if self.entry.get("note"):
            parts.append(f"<p>{html.escape(str(self.entry['note']))}</p>")
        return "\n".join(parts)

    def __repr__(self) -> str:
        return f"Published({self.spec.id!r}, {self.shown_file!r})"


def _title_of(fig_id: str) -> str:
    if fig_id.startswith("table"):
        return f"Table {fig_id[5:]}"
    return fig_id if fig_id.startswith("beyond") else f"Fig. {fig_id}"


# --------------------------------------------------------------------------------------------
# Notebook 01: the gridmap pipeline, static or with widgets
# --------------------------------------------------------------------------------------------

#: Pipeline parameters of a map's metadata that are not arguments of ``compute_gridmap``.
_NOT_PIPELINE_ARGS = ("source_image", "takeoff", "anchor", "places")


def gridmap_parameters(patrol_map: Any) -> dict[str, Any]:
    """The gridmap pipeline's parameters a shipped map was made with (its metadata)."""
    pipeline = dict((patrol_map.metadata or {}).get("pipeline") or {})
    if not pipeline or patrol_map.folder is None:
        raise ValueError(f"map {patrol_map.name!r} was not made by the gridmap pipeline (no 'pipeline' "
                         f"in its metadata.json); load a map folder made by etnapatrol gridmap")
    return {k: v for k, v in pipeline.items() if k not in _NOT_PIPELINE_ARGS}


def gridmap_stages(patrol_map: Any, **overrides: Any) -> Any:
    """Run the gridmap pipeline (thesis 4.1.1) again on a map's source image, with its own
    parameters changed by ``overrides`` (``hsv_ranges``, ``median_ksize``, ``cell_size_m``,
    ``fill_threshold``...); returns the :class:`~etnapatrol.gridmap.GridmapResult`."""
    from .gridmap import compute_gridmap, read_image

    params = gridmap_parameters(patrol_map)
    source = Path(patrol_map.folder) / patrol_map.metadata["pipeline"]["source_image"]
    params.update(overrides)
    return compute_gridmap(read_image(source), source=str(source), **params)


def gridmap_explorer(patrol_map: Any):
    """JupyterLab widgets (ipywidgets) that move the first HSV range, the median kernel and the
    cell size of a map's pipeline and redraw the four stages (Fig. 4.4). Returns the widget box."""
    import ipywidgets as widgets
    from IPython.display import Image, display

    from . import plotting
    from .maps import MapError

    params = gridmap_parameters(patrol_map)
    (lo, hi), *others = [tuple(map(tuple, r)) for r in params["hsv_ranges"]]
    names = ("H", "S", "V")
    limits = (179, 255, 255)
    sliders = [widgets.IntRangeSlider(value=(lo[i], hi[i]), min=0, max=limits[i], description=f"{names[i]} range",
                                      continuous_update=False) for i in range(3)]
    ksize = widgets.IntSlider(value=params["median_ksize"], min=1, max=15, step=2, description="median",
                              continuous_update=False)
    cell = widgets.FloatSlider(value=params["cell_size_m"], min=200, max=1500, step=50, description="cell (m)",
                               continuous_update=False)
    out = widgets.Output()

    def redraw(*_):
        ranges = [((sliders[0].value[0], sliders[1].value[0], sliders[2].value[0]),
                   (sliders[0].value[1], sliders[1].value[1], sliders[2].value[1]))] + list(others)
        out.clear_output(wait=True)
        with out:
            try:
                result = gridmap_stages(patrol_map, hsv_ranges=ranges, median_ksize=int(ksize.value),
                                        cell_size_m=float(cell.value))
            except MapError as exc:
                print(exc)
                return
            # A PNG, not the Figure: shows whatever matplotlib backend the kernel runs.
            display(Image(data=plotting.figure_png(plotting.gridmap_pipeline(result, ranges,
                                                                             median_ksize=int(ksize.value)))))

    for w in (*sliders, ksize, cell):
        w.observe(redraw, names="value")
    redraw()
    return widgets.VBox([widgets.HBox(sliders), widgets.HBox([ksize, cell]), out])


def manual_walk(patrol_map: Any, moves: int = 40, seed: int = 0, relevance: str = "interest") -> Any:
    """R after a short random legal walk from the take-off cell (as in the thesis' manual mode,
    Fig. 4.6): returns the env, whose ``relative_interest()`` is the heat map."""
    from .env import PatrolEnv

    env = PatrolEnv(map=patrol_map, relevance=relevance, obs="position", start="takeoff", max_steps=max(moves, 1))
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(moves):
        legal = np.flatnonzero(env.action_masks())
        env.step(int(rng.choice(legal)))
    return env


# --------------------------------------------------------------------------------------------
# Numbers for the thesis-vs-ours comparisons
# --------------------------------------------------------------------------------------------


def map_numbers(patrol_map: Any) -> dict[str, Any]:
    """Size, flyable cells and interest levels of a map (Figs. 4.1, 4.5, 5.13, 5.32)."""
    h, w = patrol_map.shape
    levels = np.unique(patrol_map.interest[patrol_map.metric_mask])
    return {"grid (rows x cols)": f"{h} x {w}", "cell size (m)": patrol_map.cell_size_m,
            "flyable cells": patrol_map.n_flyable, "transit cells": int(patrol_map.transit.sum()),
            "connector cells": len(patrol_map.connector_cells),
            "interest levels": [float(v) for v in levels]}


def network_layers(obs: str = "rgb", size: float = 1.0, map: str = "etna") -> list[Any]:
    """The layers (``describe_network``) of the thesis network for an observation of ``map``
    (Figs. 5.2, 5.7, 5.25), built from the model code."""
    from .env import PatrolEnv
    from .networks import build_q_network, describe_network

    env = PatrolEnv(map=map, obs=obs)
    return describe_network(build_q_network("auto", env.observation_space.shape, 8, size=size))


def run_network_layers(run: Any) -> list[Any]:
    """The layers of a trained run's Q-network."""
    from .networks import describe_network

    return describe_network(run.load_agent("best").q_net)


def network_numbers(label: str, layers: Sequence[Any]) -> dict[str, Any]:
    return {f"{label}: parameters": int(sum(layer.params for layer in layers)),
            f"{label}: layers": " -> ".join(f"{layer.kind}{list(layer.out_shape)}" for layer in layers)}


def direction_numbers(actions: np.ndarray, patrol_map: Any) -> dict[str, Any]:
    """How the greedy directions of Fig. 5.4 spread: the share of the most frequent direction,
    the number of directions used and of cells whose greedy move leaves the area."""
    from .dynamics import ACTION_DELTAS, ACTION_NAMES

    cells = np.argwhere(actions >= 0)
    a = actions[cells[:, 0], cells[:, 1]]
    counts = np.bincount(a, minlength=8)
    target = cells + ACTION_DELTAS[a]
    h, w = patrol_map.shape
    inside = (target[:, 0] >= 0) & (target[:, 0] < h) & (target[:, 1] >= 0) & (target[:, 1] < w)
    legal = np.zeros(len(a), dtype=bool)
    legal[inside] = patrol_map.grid[target[inside, 0], target[inside, 1]]
    top = int(np.argmax(counts))
    return {"most frequent direction": f"{ACTION_NAMES[top]} ({counts[top] / max(len(a), 1):.0%} of cells)",
            "directions used": int((counts > 0).sum()),
            "cells whose greedy move is illegal": int((~legal).sum())}


def best_test_numbers(label: str, replay: EpisodeReplay) -> dict[str, Any]:
    m = replay.metrics
    return {f"{label}: best test kappa": round(float(m["kappa"]), 4),
            f"{label}: best test T_eff": round(float(m["t_eff"]), 2),
            f"{label}: best test illegal moves": int(m.get("illegal_moves", 0))}


def mean_field(results: Sequence[Any] | Any, name: str = "final_interest") -> np.ndarray:
    """Mean over episodes (and seeds) of ``final_interest`` (R at the end) or ``visit_counts``."""
    results = list(results) if isinstance(results, (list, tuple)) else [results]
    return np.concatenate([np.asarray(getattr(r, name), dtype=float) for r in results]).mean(axis=0)


def kappa_subtitles(results: Mapping[str, Any]) -> dict[str, str]:
    """label -> "kappa 0.62, T_eff 85" for the heat-map figures."""
    out = {}
    for label, res in results.items():
        res = list(res) if isinstance(res, (list, tuple)) else [res]
        k = pooled_summary(res, "kappa")["mean"]
        t = pooled_summary(res, "t_eff")["mean"]
        out[label] = f"kappa {k:.0%}, T_eff {t:.0f} (mean of {sum(r.n_episodes for r in res)})"
    return out


def sweep_runs(sweep: Sweep, runs: Mapping[str, Sequence[Any]]) -> dict[str, Sequence[Any]]:
    """label -> runs of each point of a sweep, in the thesis' order (nominal marked)."""
    return {_point_label(sweep, v): runs[name] for v, name in sweep.points}


def _point_label(sweep: Sweep, value: Any) -> str:
    text = f"{value:g}" if isinstance(value, float) else str(value)
    if sweep.parameter == "network_size":
        text = f"x{value:g}"
    return f"{sweep.title} {text}" + (" (nom.)" if value == sweep.nominal else "")


def sweep_results(sweep: Sweep, runs: Mapping[str, Sequence[Any]], n_episodes: int) -> dict[str, list[Any]]:
    """label -> evaluation results of each point of a sweep (``n_episodes`` each, per seed)."""
    return {_point_label(sweep, v): evaluate_runs(runs[name], n_episodes, label=_point_label(sweep, v))
            for v, name in sweep.points}


def network_size_table(results: Mapping[str, Sequence[Any]] | None = None, map: str = "etna") -> Any:
    """Table 5.1 with our parameter counts (and our kappa, given the sweep's results)."""
    from .networks import layer_sizes
    from .plotting import Table

    sweep = SWEEPS["network_size"]
    rows = []
    for value, _ in sweep.points:
        f, l1, l2 = layer_sizes(value)
        params = sum(layer.params for layer in network_layers("rgb", value, map))
        row = [f"x{value:g}" + (" (nom.)" if value == sweep.nominal else ""), f, l1, l2, f"{params:,}"]
        if results is not None:
            s = pooled_summary(results[_point_label(sweep, value)], "kappa")
            row.append(f"{s['mean']:.2f} [{s['ci_low']:.2f}, {s['ci_high']:.2f}]")
        rows.append(row)
    columns = ["size", "filters F", "L1", "L2", "parameters (ours)"]
    if results is not None:
        columns.append("kappa (ours, 95% CI)")
    return Table(columns, rows, "Table 5.1: trained neural network sizes",
                 notes=["F, L1, L2 as in the thesis; parameters counted on the 3 x 16 x 15 Etna RGB state."])


def tuned_table(budget: Any) -> Any:
    """Table 5.2: the tuned hyperparameters, thesis beside ours (the ``tuned`` preset) and the
    value the budget trains with (epsilon-decay scaled to the budget's episodes, SPEC §5)."""
    from .agent import DQNConfig
    from .plotting import Table
    from .training import get_budget, scale_agent_config

    b = get_budget(budget)
    ours = DQNConfig.preset("tuned")
    scaled = scale_agent_config(ours, b)
    rows = [
        ["Replay Memory Size", 1000, ours.memory_size, scaled.memory_size],
        ["Batch Size", 32, ours.batch_size, scaled.batch_size],
        ["Learning Rate", "1e-4", f"{ours.learning_rate:g}", f"{scaled.learning_rate:g}"],
        ["epsilon-decay", "2e-3", f"{ours.epsilon_decay:g}", f"{scaled.epsilon_decay:.3g}"],
        ["gamma", 0.99, ours.gamma, scaled.gamma],
    ]
    return Table(["hyperparameter", "thesis", "ours (tuned preset)", f"trained at {b.name} ({b.episodes} episodes)"],
                 rows, "Table 5.2: tuned hyperparameters")


def transfer_numbers(etna: Sequence[Any], alps: Sequence[Any], label: str = "Alps") -> dict[str, Any]:
    """Fig. 5.33: kappa and T_eff on both maps and the ``label`` / Etna ratio of T_eff (``label``:
    the transfer map's name, ``Alps`` in the thesis)."""
    out = merit_numbers({"Etna": etna, label: alps})
    out[f"{label} / Etna T_eff"] = round(pooled_summary(alps, "t_eff")["mean"] / pooled_summary(etna, "t_eff")["mean"], 3)
    return out


# --------------------------------------------------------------------------------------------
# Notebook 06: beyond the thesis (classical baselines, training cost, Stable-Baselines3)
# --------------------------------------------------------------------------------------------

#: The classical policies of :mod:`etnapatrol.baselines`, in the order the figures show them.
BASELINE_NAMES = ("random", "greedy", "lawnmower", "tour", "planner", "planner-revisit")


def evaluate_baselines(map: str, n_episodes: int, *, relevance: str = "interest", max_steps: int = 300,
                       names: Sequence[str] = BASELINE_NAMES, seed: int = 0, **env_params: Any) -> dict[str, Any]:
    """Each classical baseline over ``n_episodes`` seeded episodes of ``max_steps`` moves
    (``env_params``: environment parameters, e.g. a reward law; greedy is greedy on it)."""
    from .baselines import make_baseline
    from .env import PatrolEnv
    from .evaluation import evaluate_policy

    env = PatrolEnv(map=map, relevance=relevance, obs="position", max_steps=max_steps, **env_params)
    return {name: evaluate_policy(make_baseline(name), env, n_episodes=n_episodes, seed=seed) for name in names}


class StuckPolicy:
    """A drone that always asks for the same move (north, off the map sooner or later): the
    reference for what the thesis' T_eff rewards (notebook 06, the stuck-drone table)."""

    name = "always north (stuck)"

    def reset(self, env: Any) -> None:
        pass

    def act(self, obs: Any, env: Any, action_mask: Any = None) -> int:
        return 0


#: The columns of the stuck-drone table (notebook 06): the thesis' measures, then the stuck-proof ones.
STUCK_METRICS = ("kappa", "t_eff", "weighted_idleness", "reversal_share", "longest_loop", "stuck_steps")


#: The tuned DDQN trained at the thesis' budget (results/thesis_budget/), kept by its README section.
THESIS_BUDGET_WEIGHTS = "weights/tuned_etna-thesis-seed0-best.pt"


def kept_thesis_budget_policy(results_dir: str | os.PathLike) -> tuple[Any, Any] | None:
    """``(policy, env)`` of the thesis-budget tuned DDQN if its weights are in ``results_dir``."""
    path = Path(results_dir) / THESIS_BUDGET_WEIGHTS
    return load_kept_policy(path) if path.exists() else None


def evaluate_agents(runs: Mapping[str, Sequence[Any]], n_episodes: int, labels: Mapping[str, str],
                    maps: Sequence[str] = ("etna", "alps")) -> dict[str, dict[str, list[Any]]]:
    """label -> map -> :func:`evaluate_runs` of the experiment ``<name>_<map>`` (labels: label -> name)."""
    return {label: {m: evaluate_runs(runs[f"{name}_{m}"], n_episodes, label=label) for m in maps}
            for label, name in labels.items()}


def stuck_results(agents: Mapping[str, Mapping[str, Sequence[Any]]], classical: Mapping[str, Any],
                  runs: Mapping[str, Sequence[Any]], n_episodes: int, max_steps: int,
                  results_dir: str | os.PathLike, map: str = "etna") -> dict[str, Any]:
    """The policies of the stuck-drone table: the agents (the tuned DDQN with both kept weights,
    and the thesis-budget one when its weights are there), the classical ones and a stuck drone."""
    out: dict[str, Any] = {
        "tuned DDQN (best weights)": agents["tuned DDQN"][map],
        "tuned DDQN (last weights)": evaluate_runs(runs[f"tuned_{map}"], n_episodes, which="last"),
    }
    kept = kept_thesis_budget_policy(results_dir) if map == "etna" else None
    if kept is not None:
        out["tuned DDQN, thesis budget (best weights)"] = evaluate_policy_on(kept[0], map, n_episodes, max_steps,
                                                                            env=kept[1])
    out["patrol DDQN (evaluation-selected)"] = agents["patrol DDQN"][map]
    out.update(classical[map])
    out[StuckPolicy.name] = evaluate_policy_on(StuckPolicy(), map, n_episodes, max_steps)
    return out


def stuck_table(results: Mapping[str, Sequence[Any] | Any]) -> Any:
    """label -> results: the mean of :data:`STUCK_METRICS` (with 95% intervals for the first three)."""
    from .plotting import Table

    rows = []
    for label, res in results.items():
        res = res if isinstance(res, (list, tuple)) else [res]
        row = [label]
        for metric in STUCK_METRICS:
            s = pooled_summary(res, metric)
            digits = 3 if metric in ("kappa", "reversal_share") else 1
            row.append(f"{s['mean']:.{digits}f} [{s['ci_low']:.{digits}f}, {s['ci_high']:.{digits}f}]"
                       if metric in STUCK_METRICS[:3] else f"{s['mean']:.{digits}f}")
        rows.append(row)
    return Table(["policy", "kappa", "T_eff", "weighted idleness", "reversal share", "longest loop",
                  "stuck moves"], rows, "The thesis' T_eff against the stuck-proof measures (Etna, 300 moves)")


def row_sensitivity(policy_or_network: Any, env: Any, n_observations: int = 8, seed: int = 0) -> np.ndarray:
    """Per grid row, the largest change of any Q-value when one cell of that row is redrawn
    (:func:`etnapatrol.networks.cell_sensitivity`), over observations of a random legal walk."""
    from .baselines import RandomLegalWalk
    from .networks import cell_sensitivity

    network = getattr(policy_or_network, "network", policy_or_network)
    walk = RandomLegalWalk()
    obs, _ = env.reset(seed=seed)
    walk.reset(env)
    rows = []
    for _ in range(n_observations):
        for _ in range(15):
            obs, *_ = env.step(walk.act(obs, env))
        rows.append(cell_sensitivity(network, obs).amax(dim=1).numpy())
    return np.max(rows, axis=0)


def blind_row_curves(thesis_network: Any, map: str = "etna", seed: int = 0) -> dict[str, np.ndarray]:
    """label -> per-row Q sensitivity of the thesis' network (trained weights, when given) and of a
    freshly initialised one with and without padding 2 (the finding does not depend on training)."""
    from .env import PatrolEnv
    from .networks import build_q_network

    env = PatrolEnv(map=map, obs="rgb")
    import torch

    torch.manual_seed(seed)
    curves = {}
    if thesis_network is not None:
        curves["thesis network, trained (no padding)"] = row_sensitivity(thesis_network, env, seed=seed)
    shape = env.observation_space.shape
    for padding in (0, 2):
        net = build_q_network("conv", shape, 8, size=1.0, conv_padding=padding)
        curves[f"thesis network, initialised, padding {padding}"] = row_sensitivity(net, env, seed=seed)
    return curves


def blind_row_numbers(curves: Mapping[str, np.ndarray]) -> dict[str, float]:
    """The record of the blind-row figure: each curve's value at the last row and the row before."""
    out = {}
    for label, values in curves.items():
        out[f"{label}: last row"] = float(values[-1])
        out[f"{label}: row before"] = float(values[-2])
    return out


def reward_law_table(map: str, n_episodes: int, agents: Mapping[str, Sequence[Any]], *,
                     max_steps: int = 300, names: Sequence[str] = ("greedy", "tour")) -> Any:
    """The reward laws side by side: for each law, the classical policies (greedy is greedy on that
    law) and the patrol agent trained under it: return, kappa, T_eff, weighted idleness."""
    from .plotting import Table
    from .training import preset_env

    rows = []
    for law, env_params in REWARD_LAWS.items():
        params = {**preset_env("patrol"), **env_params}
        params.pop("obs", None)
        classical = evaluate_baselines(map, n_episodes, max_steps=max_steps, names=names, **params)
        entries = [(name, [res]) for name, res in classical.items()]
        entries += [("patrol DDQN", list(agents.get(law, [])))]
        for name, res in entries:
            if not res:
                continue
            cells = [law, name]
            for metric, digits in (("return", 1), ("kappa", 3), ("t_eff", 1), ("weighted_idleness", 1)):
                sm = pooled_summary(res, metric)
                cells.append(f"{sm['mean']:.{digits}f} [{sm['ci_low']:.{digits}f}, {sm['ci_high']:.{digits}f}]")
            rows.append(cells)
    return Table(["reward law", "policy", "return", "kappa", "T_eff", "weighted idleness"], rows,
                 f"Reward laws on {map}: classical policies and the patrol agent")


def training_cost(runs: Sequence[Any]) -> dict[str, float]:
    """Wall time (s) and environment steps of a setting's training, mean over its seeds."""
    walls, steps = [], []
    for run in runs:
        ep = run.episodes
        walls.append(float(ep["wall_time"][-1]) if len(ep["wall_time"]) else float("nan"))
        steps.append(float(ep["env_steps"][-1]) if "env_steps" in ep and len(ep["env_steps"]) else
                     float(np.sum(ep["steps"])))
    return {"wall_time_s": float(np.mean(walls)), "env_steps": float(np.mean(steps))}


def cost_table(rows: Sequence[tuple[str, str, Mapping[str, float] | None, Sequence[Any]]]) -> Any:
    """The cost-and-merit table of notebook 06: rows of (policy, map, training cost or None,
    evaluation results); kappa and T_eff with 95% intervals over all episodes of all seeds."""
    from .plotting import Table

    out = []
    for policy, map_name, cost, results in rows:
        k = pooled_summary(results, "kappa")
        t = pooled_summary(results, "t_eff")
        out.append([policy, map_name,
                    "-" if cost is None else f"{cost['wall_time_s']:.0f}",
                    "-" if cost is None else f"{cost['env_steps']:.0f}",
                    len(results), f"{k['mean']:.3f} [{k['ci_low']:.3f}, {k['ci_high']:.3f}]",
                    f"{t['mean']:.1f} [{t['ci_low']:.1f}, {t['ci_high']:.1f}]"])
    return Table(["policy", "map", "training wall time (s)", "training env steps", "seeds",
                  "kappa (95% CI)", "T_eff (95% CI)"], out, "Cost and merit: DRL against classical patrolling")


def _sb3_features_extractor():
    """A small CNN features extractor for SB3 (the 16 x 15 grid is too small for NatureCNN's
    8x8 stride-4 first layer): the thesis' 5x5 stride-2 convolution, then a linear layer."""
    import torch
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from torch import nn

    class PatrolCNN(BaseFeaturesExtractor):
        def __init__(self, observation_space, features_dim: int = 256, filters: int = 16):
            super().__init__(observation_space, features_dim)
            channels = observation_space.shape[0]
            self.cnn = nn.Sequential(nn.Conv2d(channels, filters, 5, stride=2), nn.ELU(), nn.Flatten())
            with torch.no_grad():
                n = self.cnn(torch.zeros(1, *observation_space.shape)).shape[1]
            self.linear = nn.Sequential(nn.Linear(n, features_dim), nn.ELU())

        def forward(self, observations):
            return self.linear(self.cnn(observations))

    return PatrolCNN


SB3_ALGORITHMS = ("ppo", "a2c")
#: SB3's Monitor file (Monitor appends ".monitor.csv" to the name it is given).
MONITOR_FILE = "episodes.monitor.csv"


@dataclass
class SB3Run:
    """A Stable-Baselines3 run of notebook 06: its folder, episodes and model."""

    path: Path
    algorithm: str
    env_kwargs: dict[str, Any]

    @property
    def episodes(self) -> dict[str, np.ndarray]:
        from .training import filter_rewards

        ep = _read_monitor(self.path / MONITOR_FILE)
        ep["filtered_reward"] = filter_rewards(ep["reward"])
        return ep

    def make_env(self, **overrides: Any) -> Any:
        from .env import PatrolEnv

        return PatrolEnv(**{**self.env_kwargs, **overrides})

    def policy(self) -> Any:
        return SB3Policy(self.load_model(), self.algorithm.upper())

    def load_model(self) -> Any:
        import stable_baselines3 as sb3

        cls = {"ppo": sb3.PPO, "a2c": sb3.A2C}[self.algorithm]
        return cls.load(self.path / "model.zip", device="cpu")


def _read_monitor(path: Path) -> dict[str, np.ndarray]:
    import csv as _csv

    with open(path, newline="", encoding="utf-8") as f:
        rows = list(_csv.DictReader(line for line in f if not line.startswith("#")))
    out: dict[str, np.ndarray] = {}
    for key, name in (("r", "reward"), ("l", "steps"), ("t", "wall_time"), ("kappa", "kappa"),
                      ("t_eff", "t_eff"), ("coverage", "coverage"), ("illegal_moves", "illegal_moves")):
        if rows and key in rows[0]:
            out[name] = np.array([float(r[key]) for r in rows])
    out["env_steps"] = np.cumsum(out.get("steps", np.zeros(0)))
    return out


class SB3Policy:
    """An SB3 model behind the evaluation interface (batched ``predict``, masks ignored)."""

    def __init__(self, model: Any, name: str):
        self.model = model
        self.name = name

    def reset(self, env: Any = None) -> None:
        """Memoryless."""

    def predict(self, obs: Any, deterministic: bool = True, action_mask: Any = None):
        actions, _ = self.model.predict(np.asarray(obs, dtype=np.float32), deterministic=deterministic)
        return actions, None

    def act(self, obs: Any, env: Any = None, action_mask: Any = None) -> int:
        return int(self.predict(obs[None])[0][0])


def train_sb3(algorithm: str, env_kwargs: Mapping[str, Any], budget: Any, seed: int,
              runs_dir: str | os.PathLike) -> SB3Run:
    """Train SB3's PPO or A2C (default hyperparameters, the small CNN above) on the patrol env,
    unchanged, for the budget's episodes x moves; cached by a hash of the settings."""
    import hashlib

    from .training import get_budget

    if algorithm not in SB3_ALGORITHMS:
        raise ValueError(f"unknown SB3 algorithm {algorithm!r}; use one of {SB3_ALGORITHMS}")
    b = get_budget(budget)
    env_kwargs = {**dict(env_kwargs), "max_steps": b.max_steps}
    import stable_baselines3 as sb3

    key = json.dumps({"algorithm": algorithm, "env": _jsonable(env_kwargs), "budget": dataclasses.asdict(b),
                      "seed": int(seed), "sb3": sb3.__version__, "v": 1}, sort_keys=True, default=str)
    folder = Path(runs_dir) / "sb3" / f"{algorithm}-{hashlib.sha256(key.encode()).hexdigest()[:12]}"
    run = SB3Run(folder, algorithm, env_kwargs)
    if (folder / "done.json").exists():
        return run
    from stable_baselines3.common.monitor import Monitor

    from .env import PatrolEnv

    folder.mkdir(parents=True, exist_ok=True)
    env = Monitor(PatrolEnv(**env_kwargs), str(folder / "episodes"),
                  info_keywords=("kappa", "t_eff", "coverage", "illegal_moves"))
    total = b.episodes * b.max_steps
    policy_kwargs = {"normalize_images": False}
    policy = "MlpPolicy"
    if len(env.observation_space.shape) == 3:
        policy_kwargs["features_extractor_class"] = _sb3_features_extractor()
    if algorithm == "ppo":
        n_steps = min(2048, total)
        model = sb3.PPO(policy, env, n_steps=n_steps, batch_size=min(64, n_steps), seed=int(seed),
                        policy_kwargs=policy_kwargs, device="cpu", verbose=0)
    else:
        model = sb3.A2C(policy, env, seed=int(seed), policy_kwargs=policy_kwargs, device="cpu", verbose=0)
    start = time.perf_counter()
    model.learn(total_timesteps=total)
    model.save(folder / "model.zip")
    env.close()
    (folder / "config.json").write_text(key + "\n", encoding="utf-8")
    (folder / "done.json").write_text(json.dumps({"wall_time_s": time.perf_counter() - start}) + "\n",
                                      encoding="utf-8")
    return run


def sb3_training_cost(run: SB3Run) -> dict[str, float]:
    done = json.loads((run.path / "done.json").read_text(encoding="utf-8"))
    ep = run.episodes
    return {"wall_time_s": float(done["wall_time_s"]), "env_steps": float(ep["env_steps"][-1]) if len(ep["env_steps"]) else 0.0}


# --------------------------------------------------------------------------------------------
# Groupings the notebooks show together
# --------------------------------------------------------------------------------------------


def training_numbers_of(curves: Mapping[str, Sequence[Any]]) -> dict[str, Any]:
    """:func:`training_numbers` of every label of a learning-curve figure, in one dict."""
    out: dict[str, Any] = {}
    for label, runs in curves.items():
        out.update(training_numbers(label, list(runs) if isinstance(runs, (list, tuple)) else [runs]))
    return out


def reward_sweep_runs(runs: Mapping[str, Sequence[Any]]) -> dict[str, Sequence[Any]]:
    """label -> runs of the reward-parameter sweeps (beyond the thesis), nominal once per parameter."""
    return {label: r for s in REWARD_SWEEPS.values() for label, r in sweep_runs(s, runs).items()}


def reward_sweep_results(runs: Mapping[str, Sequence[Any]], n_episodes: int) -> dict[str, list[Any]]:
    """label -> evaluation results of the reward-parameter sweeps; the shared nominal run is
    evaluated once and shown under each parameter's label."""
    cache: dict[str, list[Any]] = {}
    out: dict[str, list[Any]] = {}
    for sweep in REWARD_SWEEPS.values():
        for value, name in sweep.points:
            if name not in cache:
                cache[name] = evaluate_runs(runs[name], n_episodes, label=_point_label(sweep, value))
            out[_point_label(sweep, value)] = cache[name]
    return out


def network_size_layers(map: str = "etna") -> dict[str, list[Any]]:
    """``"x2"`` ... ``"x0.1"`` -> the layers of the Table 5.1 networks (Fig. 5.25)."""
    return {f"x{s:g}": network_layers("rgb", s, map) for s, _ in SWEEPS["network_size"].points}


def agents_comparison(agents: Mapping[str, Mapping[str, Sequence[Any]]],
                      classical: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """``"<policy>, <map>"`` -> results: each agent (label -> map -> results), then the classical
    policies, map by map (notebook 06)."""
    out: dict[str, Any] = {}
    for map_name in next(iter(agents.values()), {}):
        for label, by_map in agents.items():
            out[f"{label}, {map_name}"] = by_map[map_name]
        for name, res in classical.get(map_name, {}).items():
            out[f"{name}, {map_name}"] = res
    return out


def evaluate_policy_on(policy: Any, map: str, n_episodes: int, max_steps: int = 300, *,
                       env: Any = None, relevance: str = "interest", seed: int = 0) -> Any:
    """``policy`` over ``n_episodes`` seeded episodes of ``max_steps`` moves on ``map`` (or on
    ``env``'s parameters with ``max_steps`` moves, for an agent that needs its own observation)."""
    from .env import PatrolEnv
    from .evaluation import evaluate_policy

    if env is None:
        env = PatrolEnv(map=map, relevance=relevance, obs="position", max_steps=max_steps)
    elif env.params.max_steps != max_steps:
        env = PatrolEnv(**{**env.init_kwargs, "max_steps": max_steps})
    return evaluate_policy(policy, env, n_episodes=n_episodes, seed=seed)


def maps_comparison(drl: Mapping[str, Sequence[Any]], classical: Mapping[str, Mapping[str, Any]],
                    drl_label: str = "tuned DDQN") -> dict[str, Any]:
    """``"<policy>, <map>"`` -> results, the DRL policy first on each map (notebook 06)."""
    out: dict[str, Any] = {}
    for map_name in drl:
        out[f"{drl_label}, {map_name}"] = drl[map_name]
        for name, res in classical.get(map_name, {}).items():
            out[f"{name}, {map_name}"] = res
    return out


def cost_rows(runs: Mapping[str, Sequence[Any]], drl: Mapping[str, Sequence[Any]],
              classical: Mapping[str, Mapping[str, Any]], drl_label: str = "tuned DDQN") -> list[tuple]:
    """Rows of :func:`cost_table`: the DRL policy with its training cost, then each baseline (no training)."""
    rows: list[tuple] = [(drl_label, m, training_cost(runs[f"tuned_{m}"]), drl[m]) for m in drl]
    rows += [(name, m, None, [res]) for m in classical for name, res in classical[m].items()]
    return rows


def network_numbers_of(layers: Mapping[str, Sequence[Any]]) -> dict[str, int]:
    """``"<label>: parameters"`` of each network of a diagram."""
    return {f"{label}: parameters": int(sum(layer.params for layer in ls)) for label, ls in layers.items()}


def mean_fields(results: Mapping[str, Any], name: str = "final_interest") -> dict[str, np.ndarray]:
    """:func:`mean_field` of each label."""
    return {label: mean_field(res, name) for label, res in results.items()}


def table_column(table: Any, column: str) -> dict[str, Any]:
    """``"<first cells of a row>"`` -> the row's value in ``column`` (a table's numbers for the record)."""
    j = list(table.columns).index(column)
    return {", ".join(str(v) for v in row[:2]) + f": {column}": row[j] for row in table.rows}


def train_sb3_all(env_kwargs: Mapping[str, Any], budget: Any, seeds: Sequence[int],
                  runs_dir: str | os.PathLike) -> dict[str, list[SB3Run]]:
    """``"PPO"``, ``"A2C"`` -> their runs, one per seed (:func:`train_sb3`)."""
    return {algo.upper(): [train_sb3(algo, env_kwargs, budget, s, runs_dir) for s in seeds]
            for algo in SB3_ALGORITHMS}


def evaluate_sb3(runs: Mapping[str, Sequence[SB3Run]], n_episodes: int, seed: int = 0) -> dict[str, list[Any]]:
    """Each SB3 run's deterministic policy over ``n_episodes`` seeded episodes (SPEC §3)."""
    from .evaluation import evaluate_policy

    return {label: [evaluate_policy(r.policy(), r.make_env(), n_episodes=n_episodes, seed=seed) for r in rs]
            for label, rs in runs.items()}


#: The figures of merit of notebook 06: the thesis' two and the stuck-proof one.
MERIT_METRICS = ("kappa", "t_eff", "weighted_idleness")


def agents_vs_baselines_note(agents: Mapping[str, Mapping[str, Sequence[Any]]],
                             classical: Mapping[str, Mapping[str, Any]]) -> str:
    """:func:`drl_vs_baselines_note` for each agent (label -> map -> results)."""
    return " ".join(drl_vs_baselines_note(res, classical, drl_label=label) for label, res in agents.items())


def drl_vs_baselines_note(drl: Mapping[str, Sequence[Any]], classical: Mapping[str, Mapping[str, Any]],
                          drl_label: str = "tuned DDQN") -> str:
    """One sentence per map, from the data: the best classical policy (highest kappa, then lowest
    T_eff) against the DRL policy, and whether their 95% intervals separate them."""
    sentences = []
    for map_name, results in drl.items():
        ours_k, ours_t = pooled_summary(results, "kappa"), pooled_summary(results, "t_eff")
        scored = []
        for name, res in classical.get(map_name, {}).items():
            scored.append((pooled_summary([res], "kappa"), pooled_summary([res], "t_eff"), name))
        if not scored:
            continue
        best_k, best_t, best = max(scored, key=lambda x: (round(x[0]["mean"], 3), -x[1]["mean"]))

        def compare(a, b, higher_is_better):
            if a["ci_low"] > b["ci_high"]:
                return "better" if higher_is_better else "worse"
            if a["ci_high"] < b["ci_low"]:
                return "worse" if higher_is_better else "better"
            return "not distinguishable"

        sentences.append(
            f"{map_name}: {drl_label} kappa {ours_k['mean']:.2f} and T_eff {ours_t['mean']:.1f} against the best "
            f"classical policy ({best}) at kappa {best_k['mean']:.2f} and T_eff {best_t['mean']:.1f}; the DDQN is "
            f"{compare(ours_k, best_k, True)} in kappa and {compare(ours_t, best_t, False)} in T_eff (95% intervals).")
    return " ".join(sentences)
