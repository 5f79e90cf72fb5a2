"""The analyses behind the thesis' figures: runs evaluated and pooled over seeds, best test
episodes flown again, preferred directions, the sweeps' points, Tables 5.1 and 5.2, and the
numbers each figure records beside the thesis' own."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..problem.metrics import LOWER_IS_BETTER
from .experiments import REWARD_SWEEPS, SWEEPS, Sweep
from .run_records import derived_arrays, derived_evaluation, derived_json

__all__ = [
    "EpisodeReplay",
    "best_test",
    "best_test_numbers",
    "direction_numbers",
    "evaluate_runs",
    "evaluation_parameters",
    "kappa_subtitles",
    "map_numbers",
    "mean_field",
    "mean_fields",
    "merit_numbers",
    "network_layers",
    "network_numbers",
    "network_numbers_of",
    "network_size_layers",
    "network_size_table",
    "pooled_summary",
    "preferred_directions",
    "replay_episode",
    "reward_sweep_results",
    "reward_sweep_runs",
    "run_network_layers",
    "run_preferred_directions",
    "seeds_by_label",
    "stuck_caption",
    "sweep_arms",
    "sweep_results",
    "sweep_runs",
    "table_column",
    "training_numbers",
    "training_numbers_of",
    "transfer_numbers",
    "tuned_table",
]


# --------------------------------------------------------------------------------------------
# Evaluating runs and flying episodes again
# --------------------------------------------------------------------------------------------


def evaluation_parameters(n_episodes: int = 20, *, seed: int = 0, which: str = "best", masked: bool = False,
                          env_overrides: Mapping[str, Any] | None = None, protocol: str = "greedy",
                          epsilon: float | None = None, start: str | None = None) -> dict[str, Any]:
    """The key of a recorded evaluation (:func:`evaluate_runs`): the greedy protocol from the
    env's own starts keeps the key it had before protocols existed, so its records still answer."""
    parameters = {"n_episodes": int(n_episodes), "seed": int(seed), "which": which, "masked": bool(masked),
                  "env_overrides": dict(env_overrides or {})}
    if protocol != "greedy" or epsilon is not None:
        parameters["protocol"] = protocol
        parameters["epsilon"] = epsilon
    if start not in (None, "random"):  # the study's runs start at random cells: "random" is their own rule
        parameters["start"] = start
    return parameters


def evaluate_runs(runs: Sequence[Any], n_episodes: int = 20, *, seed: int = 0, which: str = "best",
                  masked: bool = False, label: str | None = None,
                  env_overrides: Mapping[str, Any] | None = None, protocol: str = "greedy",
                  epsilon: float | None = None, start: str | None = None, retrain: bool = True) -> list[Any]:
    """Evaluate each run's kept weights (``best``: the thesis' best-reward episode) over
    ``n_episodes`` seeded episodes (SPEC §3) under a test ``protocol`` (``greedy``; ``thesis``:
    epsilon-greedy at the run's final training epsilon) from the ``start`` reading; one
    EvaluationResult per run, named ``label``.

    A run with a record (the study's runs) answers from it when it holds this evaluation, and
    records it otherwise (:func:`~etnapatrol.study.run_records.derived`); ``retrain=False``: a
    run known by its record only is never trained again for it (RecordMissingError instead)."""
    from ..measures.evaluation import evaluate_policy

    overrides = dict(env_overrides or {})
    parameters = evaluation_parameters(n_episodes, seed=seed, which=which, masked=masked, env_overrides=overrides,
                                       protocol=protocol, epsilon=epsilon, start=start)
    results = []
    for run in runs:
        def compute(run):
            env = run.make_env(**overrides)
            policy = getattr(run, "kept_policy", None) or run.load_agent(which, env=env).policy(which)
            policy.training_epsilon = run.config.final_epsilon()
            return evaluate_policy(policy, env, n_episodes=n_episodes, seed=seed, masked=masked,
                                   protocol=protocol, epsilon=epsilon, start=start)

        result = derived_evaluation(run, parameters, compute, retrain=retrain)
        if label is not None:
            result.policy = label
        results.append(result)
    return results


def pooled_summary(results: Sequence[Any], metric: str) -> dict[str, float]:
    """mean, std and 95% interval of ``metric`` over several results (the seeds of one setting).

    With several seeds the interval (``ci_low``, ``ci_high``) is over the seeds: the percentile bootstrap
    interval of the mean of the seed means (``seed_means``), the spread that a new training run
    would show; the bootstrap interval over all their episodes is kept as ``episode_ci_low`` /
    ``episode_ci_high``. With one seed it is the bootstrap interval over its episodes."""
    from ..measures.evaluation import seed_interval, summarize

    values = np.concatenate([np.asarray(r.metrics[metric], dtype=float) for r in results])
    out = dict(summarize(values))
    seed_means = np.array([np.nanmean(r.metrics[metric]) for r in results])
    out["n_seeds"] = len(results)
    out["seed_means"] = [round(float(m), 4) for m in seed_means]
    out["episode_ci_low"], out["episode_ci_high"] = out["ci_low"], out["ci_high"]
    out["seed_ci_low"], out["seed_ci_high"] = seed_interval(seed_means)
    if len(results) > 1:
        out["mean"] = float(np.nanmean(seed_means))
        out["ci_low"], out["ci_high"] = out["seed_ci_low"], out["seed_ci_high"]
    return out


def merit_numbers(results: Mapping[str, Sequence[Any] | Any], metrics: Sequence[str] = ("kappa", "t_eff")
                  ) -> dict[str, Any]:
    """Our numbers for a figures-of-merit figure: for each label and metric, the mean with its
    95% interval (over the seeds where there are several, with the seed means), and the best episode (max kappa, min T_eff), keyed like the registry's
    ``thesis_numbers`` (``"DDQN: kappa (max)"``)."""
    out: dict[str, Any] = {}
    for label, res in results.items():
        res = list(res) if isinstance(res, (list, tuple)) else [res]
        for m in metrics:
            s = pooled_summary(res, m)
            values = np.concatenate([r.metrics[m] for r in res])
            name = "T_eff" if m == "t_eff" else m
            out[f"{label}: {name} (mean)"] = round(s["mean"], 4)
            if len(res) > 1:
                out[f"{label}: {name} (95% CI over {len(res)} seeds)"] = [round(s["ci_low"], 4),
                                                                         round(s["ci_high"], 4)]
                out[f"{label}: {name} (seed means)"] = s["seed_means"]
            else:
                out[f"{label}: {name} (95% CI)"] = [round(s["ci_low"], 4), round(s["ci_high"], 4)]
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
    """The best test episode of an evaluation (thesis: "best found test"), flown again (or read
    from the run's record)."""
    i = result.best_episode(metric)
    seed = int(result.seed + i)

    def compute(run) -> dict[str, np.ndarray]:
        env = run.make_env()
        policy = run.load_agent(which, env=env).policy(which)
        replay = replay_episode(policy, env, seed=seed, masked=result.masked)
        names = sorted(replay.metrics)
        return {"final_obs": replay.final_obs, "visit_counts": replay.visit_counts,
                "relative_interest": replay.relative_interest, "rgb": replay.rgb,
                "agent_cell": np.asarray(replay.agent_cell), "metric_names": np.asarray(names),
                "metric_values": np.asarray([replay.metrics[k] for k in names], dtype=np.float64)}

    data = derived_arrays(run, "best_test", {"seed": seed, "which": which, "masked": bool(result.masked)}, compute)
    metrics = {str(k): float(v) for k, v in zip(data["metric_names"], data["metric_values"])}
    return EpisodeReplay(seed=seed, final_obs=data["final_obs"], visit_counts=data["visit_counts"],
                         relative_interest=data["relative_interest"],
                         agent_cell=(int(data["agent_cell"][0]), int(data["agent_cell"][1])), metrics=metrics,
                         rgb=data["rgb"])


def _trailing_cells(path: np.ndarray, n_cells: int) -> tuple[list[tuple[int, int]], int]:
    """The last ``n_cells`` distinct cells of ``path`` (T + 1, 2) and the moves spent on them at its end."""
    cells: list[tuple[int, int]] = []
    start = path.shape[0] - 1
    for t in range(path.shape[0] - 1, -1, -1):
        cell = (int(path[t, 0]), int(path[t, 1]))
        if cell not in cells:
            if len(cells) == n_cells:
                break
            cells.append(cell)
        start = t
    return cells, path.shape[0] - 1 - start


def stuck_caption(result: Any, metric: str = "kappa") -> str | None:
    """The caption a best-test figure needs when its drone is stuck (``None`` when it is not):
    the best episode of ``result`` (as :func:`best_test` picks it) ends on at most two cells
    for :data:`~etnapatrol.problem.metrics.STUCK_MIN_MOVES` moves or more, or a quarter of its
    moves or more are illegal (the drone stays where it is). The thesis' figures do not say it;
    a reader of the heat map must not take a stuck drone for a patrol."""
    from ..problem.metrics import STUCK_MIN_MOVES

    i = result.best_episode(metric)
    path = np.asarray(result.paths[i])
    moves = path.shape[0] - 1
    illegal = int(result.metrics["illegal_moves"][i])
    cells, tail = _trailing_cells(path, 1)  # stuck in one cell...
    if tail < STUCK_MIN_MOVES:
        cells, tail = _trailing_cells(path, 2)  # ...or looping over two
    if tail < STUCK_MIN_MOVES and 4 * illegal < moves:
        return None
    where = " and ".join(f"(row {r}, col {c})" for r, c in sorted(cells))
    where = f"{'cells' if len(cells) > 1 else 'the cell'} {where}"
    parts = []
    if tail >= STUCK_MIN_MOVES:
        parts.append(f"its last {tail} of {moves} moves stay on {where}")
    if 4 * illegal >= moves:
        parts.append(f"{illegal} of its {moves} moves are illegal (the drone stays in its cell)")
    return (f"The drone of this test is stuck: {'; '.join(parts)}. Its kappa and T_eff count the cells "
            f"it covered before; the weighted idleness ({float(result.metrics['weighted_idleness'][i]):.0f} moves) "
            "does not forgive the stop.")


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
    from ..learning.networks import build_q_network, describe_network
    from ..problem.env import PatrolEnv

    env = PatrolEnv(map=map, obs=obs)
    return describe_network(build_q_network("auto", env.observation_space.shape, 8, size=size))


def run_network_layers(run: Any) -> list[Any]:
    """The layers of a trained run's Q-network (read from its record when it holds them)."""
    import dataclasses

    from ..learning.networks import LayerInfo, describe_network

    def compute(run) -> list[dict[str, Any]]:
        return [dataclasses.asdict(layer) for layer in describe_network(run.load_agent("best").q_net)]

    rows = derived_json(run, "network_layers", {}, compute)
    return [LayerInfo(**{k: tuple(v) if isinstance(v, list) else v for k, v in row.items()}) for row in rows]


def run_preferred_directions(run: Any, patrol_map: Any, which: str = "best") -> np.ndarray:
    """:func:`preferred_directions` of a run's kept weights (read from its record when there)."""
    def compute(run) -> dict[str, np.ndarray]:
        return {"directions": preferred_directions(run.load_agent(which).policy(which), patrol_map)}

    return derived_arrays(run, "preferred_directions", {"which": which}, compute)["directions"]


def network_numbers(label: str, layers: Sequence[Any]) -> dict[str, Any]:
    return {f"{label}: parameters": int(sum(layer.params for layer in layers)),
            f"{label}: layers": " -> ".join(f"{layer.kind}{list(layer.out_shape)}" for layer in layers)}


def direction_numbers(actions: np.ndarray, patrol_map: Any) -> dict[str, Any]:
    """How the greedy directions of Fig. 5.4 spread: the share of the most frequent direction,
    the number of directions used and of cells whose greedy move leaves the area."""
    from ..problem.dynamics import ACTION_DELTAS, ACTION_NAMES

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
    return {_point_label(sweep, v, runs[name]): runs[name] for v, name in sweep.points}


def _point_label(sweep: Sweep, value: Any, point_runs: Sequence[Any] | None = None) -> str:
    """A sweep point's label: the thesis' value (nominal marked); an epsilon-decay that the
    budget rescaled to its episodes (:meth:`~etnapatrol.runs.budgets.Budget.scaled_decay`) also
    names the decay its runs trained with, so the label never passes one for the other."""
    text = f"{value:g}" if isinstance(value, float) else str(value)
    if sweep.parameter == "network_size":
        text = f"x{value:g}"
    label = f"{sweep.title} {text}" + (" (nom.)" if value == sweep.nominal else "")
    if sweep.parameter == "epsilon_decay" and point_runs:
        trained = float(point_runs[0].config.agent_config().epsilon_decay)
        if not np.isclose(trained, float(value)):
            label += f", rescaled: {trained:.2g}"
    return label


def seeds_by_label(runs: Mapping[str, Sequence[Any]]) -> list[int] | dict[str, list[int]]:
    """The training seeds behind a figure of ``runs`` (label -> runs): one list when every label
    has the same seeds, else label -> its seeds (a sweep's points are trained over fewer seeds
    than its nominal arm), so that a record never names seeds a label was not trained with."""
    by = {label: sorted(int(r.config.seed) for r in rs) for label, rs in runs.items()}
    first = next(iter(by.values()), [])
    return first if all(v == first for v in by.values()) else by


def sweep_arms(sweep: Sweep, runs: Mapping[str, Sequence[Any]], results: Mapping[str, Sequence[Any]]
               ) -> dict[str, tuple[str, Sequence[Any], Sequence[Any]]]:
    """label -> (experiment, its runs, their results) of each point of a sweep: the arms of
    :func:`~etnapatrol.study.readings.merit_comparison`."""
    return {_point_label(sweep, v, runs[name]): (name, runs[name], results[_point_label(sweep, v, runs[name])])
            for v, name in sweep.points}


def sweep_results(sweep: Sweep, runs: Mapping[str, Sequence[Any]], n_episodes: int) -> dict[str, list[Any]]:
    """label -> evaluation results of each point of a sweep (``n_episodes`` each, per seed)."""
    return {_point_label(sweep, v, runs[name]): evaluate_runs(runs[name], n_episodes,
                                                               label=_point_label(sweep, v, runs[name]))
            for v, name in sweep.points}


def network_size_table(results: Mapping[str, Sequence[Any]] | None = None, map: str = "etna") -> Any:
    """Table 5.1 with our parameter counts (and our kappa, given the sweep's results)."""
    from ..learning.networks import layer_sizes
    from ..plotting import Table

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
    from ..learning.config import DQNConfig
    from ..plotting import Table
    from ..runs.budgets import get_budget
    from ..runs.config import scale_agent_config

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
