"""Evaluation shared by agents and baselines (SPEC §3): N episodes of ``max_steps`` moves from
seeded random starts, per-episode metrics, the visit-count and R maps the heat-map figures need,
and mean, std and a 95% bootstrap interval.

Episode ``i`` starts from ``env.reset(seed=seed + i)``, so two policies evaluated with the same
seed fly from the same start cells. A policy with an SB3-style batched ``predict`` (the DQN
agents) is evaluated on all episodes at once in a :class:`PatrolVectorEnv`; the result is the same
as one episode after the other, only faster.

A :class:`TestProtocol` names how a trained policy is tested (:data:`PROTOCOLS`): ``greedy``,
the strict test (every move the policy's own), and ``thesis``, the thesis' own test: its code acts
only through an epsilon-greedy ``take_action`` at the agent's current epsilon and never resets it
after training, so its 20 tests ran epsilon-greedy at the end of training's epsilon. Each protocol
takes the start reading (the env's random start cells, or the map's take-off cell) as an option.
"""

from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from ..files import atomic_path
from ..problem.env import PatrolEnv, PatrolVectorEnv
from ..problem.metrics import LOWER_IS_BETTER, METRIC_NAMES, metrics_from_log, path_metrics


__all__ = [
    "EvaluationResult",
    "PROTOCOLS",
    "START_READINGS",
    "TestProtocol",
    "VERDICTS",
    "best_of",
    "confidence_interval",
    "difference_interval",
    "difference_reading",
    "evaluate_policy",
    "get_protocol",
    "interval_cell",
    "over_seeds",
    "paired_difference",
    "record_flights",
    "seed_cell",
    "seed_interval",
    "summarize",
    "trend_verdict",
]


#: The start readings of a test: the env's own rule (``None``), random flyable cells, the take-off cell.
START_READINGS = ("random", "takeoff")


@dataclass(frozen=True)
class TestProtocol:
    """How a trained policy is tested.

    Attributes:
        name: the protocol's name, recorded with every result (``greedy``, ``thesis``, or custom).
        epsilon: the probability of a uniformly random move (any of the 8, legal or not, as the
            thesis' ``take_action``) at each step; ``None``: the policy's own epsilon at the end
            of its training (``policy.training_epsilon``), which the thesis' tests ran at.
        start: ``"random"`` (seeded random flyable cells), ``"takeoff"`` (the map's take-off
            cell), or ``None``: the env's own start rule (``PatrolParams.start``).
    """

    __test__ = False  # not a pytest class

    name: str
    epsilon: float | None = 0.0
    start: str | None = None

    def __post_init__(self) -> None:
        if self.epsilon is not None and not 0.0 <= float(self.epsilon) <= 1.0:
            raise ValueError(f"protocol {self.name!r}: epsilon={self.epsilon!r}: use a probability in [0, 1] "
                             "(or None for the policy's final training epsilon)")
        if self.start is not None and self.start not in START_READINGS:
            raise ValueError(f"protocol {self.name!r}: start={self.start!r}: use one of "
                             f"{', '.join(START_READINGS)} (or None for the env's own start rule)")

    def resolve_epsilon(self, policy: Any) -> float:
        """The epsilon this protocol tests ``policy`` at."""
        if self.epsilon is not None:
            return float(self.epsilon)
        eps = getattr(policy, "training_epsilon", None)
        if eps is None:
            raise ValueError(
                f"protocol {self.name!r} tests at the policy's final training epsilon, and "
                f"{_policy_name(policy)!r} has none (not a trained agent's policy): pass epsilon=E "
                "(etnapatrol evaluate --epsilon E)")
        return float(eps)


#: The named test protocols: ``greedy`` (ours: the strict test) and ``thesis`` (its code's).
PROTOCOLS: dict[str, TestProtocol] = {
    "greedy": TestProtocol("greedy", epsilon=0.0),
    "thesis": TestProtocol("thesis", epsilon=None),
}


def get_protocol(protocol: str | TestProtocol = "greedy", *, epsilon: float | None = None,
                 start: str | None = None) -> TestProtocol:
    """The protocol named ``protocol`` (or ``protocol`` itself), with ``epsilon`` / ``start`` set
    where given (a protocol whose epsilon is changed is named ``<name>@eps<E>``)."""
    if not isinstance(protocol, TestProtocol):
        if protocol not in PROTOCOLS:
            raise ValueError(f"unknown test protocol {protocol!r}; use one of {', '.join(PROTOCOLS)}")
        protocol = PROTOCOLS[protocol]
    if epsilon is not None and epsilon != protocol.epsilon:
        protocol = replace(protocol, name=f"{protocol.name}@eps{float(epsilon):g}", epsilon=float(epsilon))
    if start is not None:
        protocol = replace(protocol, start=start)
    return protocol


def confidence_interval(values: np.ndarray, confidence: float = 0.95, n_resamples: int = 2000,
                        seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean (scipy.stats.bootstrap)."""
    values = np.asarray(values, dtype=np.float64)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return float("nan"), float("nan")
    if values.size == 1 or np.all(values == values[0]):
        return float(values[0]), float(values[0])
    res = stats.bootstrap((values,), np.mean, confidence_level=confidence, n_resamples=n_resamples,
                          method="percentile", rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def seed_interval(seed_means: np.ndarray, confidence: float = 0.95, n_resamples: int = 10_000,
                  seed: int = 0) -> tuple[float, float]:
    """95% interval of the mean over training seeds (one value per seed): the percentile
    bootstrap over the seed means (scipy.stats.bootstrap), so it stays within the values' range
    (a kappa interval never leaves [0, 1]; a Student-t interval over five seeds can: [-0.014,
    0.167] was drawn for a kappa before). With few seeds it is narrower than a t interval, so
    read it with the seed means beside it (every table and figure gives them)."""
    return confidence_interval(seed_means, confidence, n_resamples=n_resamples, seed=seed)


def over_seeds(summaries: list[dict], metrics) -> dict[str, tuple[float, float, float]]:
    """metric -> (mean of the seed means, its 95% interval over seeds) of per-seed summaries
    (``EvaluationResult.summary()``, one a seed); one summary: its mean and its interval over the
    episodes (an interval over one seed has zero width). What the tables of learned rows read."""
    if not summaries:
        raise ValueError("over_seeds: no summaries (no seed recorded)")
    if len(summaries) == 1:
        s = summaries[0]
        return {m: (s[m]["mean"], s[m]["ci_low"], s[m]["ci_high"]) for m in metrics}
    values = {}
    for metric in metrics:
        means = np.array([s[metric]["mean"] for s in summaries])
        values[metric] = (float(means.mean()), *seed_interval(means))
    return values


def paired_difference(runs, control) -> tuple[float, float, float]:
    """(mean, low, high) of how much ``runs`` (one sequence of per-episode values a seed) differ
    from ``control`` (the same episodes, from the same seeded starts, of one deterministic policy),
    start by start: each seed's mean paired difference, their mean over seeds and its 95% interval
    over seeds (:func:`seed_interval`); one seed: the interval over its episodes. Pairing takes the
    start cells' spread out of the interval, so a small change reads as a change or as none."""
    control = np.asarray(control, dtype=np.float64)
    runs = [np.asarray(run, dtype=np.float64) for run in runs]
    if not runs or any(run.shape != control.shape for run in runs):
        raise ValueError(f"paired_difference: give one or more runs of {control.shape[0]} episodes each, "
                         f"flown from the control's starts (got {[run.shape[0] for run in runs]} episodes)")
    diffs = [run - control for run in runs]
    if len(diffs) == 1:
        return (float(diffs[0].mean()), *confidence_interval(diffs[0]))
    means = np.array([d.mean() for d in diffs])
    return (float(means.mean()), *seed_interval(means))


def difference_reading(low: float, high: float) -> str:
    """What a paired difference's 95% interval (:func:`paired_difference`: run minus control) reads
    as: "lower" when it lies below 0, "higher" above, else "no difference distinguishable"."""
    return "lower" if high < 0 else "higher" if low > 0 else "no difference distinguishable"


def best_of(summaries: dict[str, dict], metric: str, min_kappa: float = 0.0) -> tuple[str, float]:
    """(name, mean) of the policy with the lowest mean ``metric`` among ``summaries`` (name ->
    summary) whose mean kappa is at least ``min_kappa``: the bar a goal table holds a row to."""
    eligible = {n: s for n, s in summaries.items() if s["kappa"]["mean"] >= min_kappa}
    name = min(eligible, key=lambda n: eligible[n][metric]["mean"])
    return name, eligible[name][metric]["mean"]


def seed_cell(value: tuple[float, float, float], digits: int = 1) -> str:
    """``mean [low, high]`` of one metric of :func:`over_seeds` (the tables' cell)."""
    mean, low, high = value
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def difference_interval(a: np.ndarray, b: np.ndarray, confidence: float = 0.95, n_resamples: int = 10_000,
                        seed: int = 0) -> tuple[float, float, float]:
    """(mean(a) - mean(b), low, high): the difference of two arms' seed means with its
    percentile-bootstrap interval, each arm's seeds resampled on their own (two independent
    samples, scipy.stats.bootstrap); no interval (nan) when an arm has a single seed."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size == 0 or b.size == 0:
        return float("nan"), float("nan"), float("nan")
    diff = float(a.mean() - b.mean())
    if a.size < 2 or b.size < 2:  # one seed says nothing of the spread between seeds
        return diff, float("nan"), float("nan")
    if np.all(a == a[0]) and np.all(b == b[0]):
        return diff, diff, diff
    res = stats.bootstrap((a, b), lambda x, y, axis=-1: np.mean(x, axis=axis) - np.mean(y, axis=axis),
                          confidence_level=confidence, n_resamples=n_resamples, method="percentile",
                          vectorized=True, paired=False, rng=np.random.default_rng(seed))
    return diff, float(res.confidence_interval.low), float(res.confidence_interval.high)


#: The three verdicts of a trend test.
VERDICTS = ("reproduced", "contradicted", "not distinguishable")


def trend_verdict(low: float, high: float, expected_sign: int) -> str:
    """The verdict on a claimed trend from the interval of the difference (first arm minus
    second): ``reproduced`` when the whole interval lies on the claimed side of 0
    (``expected_sign`` +1: the first arm is higher, -1: lower), ``contradicted`` when it lies
    wholly on the other side, else ``not distinguishable``. ``expected_sign`` 0 is a claim of no
    difference: ``reproduced`` when the interval holds 0, else ``contradicted``."""
    if expected_sign not in (1, 0, -1):
        raise ValueError(f"expected_sign={expected_sign!r}: use +1 (first arm higher), -1 (lower) or 0 (no difference)")
    if not (np.isfinite(low) and np.isfinite(high)):
        return "not distinguishable"
    if expected_sign == 0:
        return "reproduced" if low <= 0 <= high else "contradicted"
    lo, hi = sorted((expected_sign * low, expected_sign * high))
    if lo > 0:
        return "reproduced"
    if hi < 0:
        return "contradicted"
    return "not distinguishable"


def summarize(values: np.ndarray) -> dict[str, float]:
    """mean, std, 95% bootstrap interval (and n) of one metric over episodes."""
    values = np.asarray(values, dtype=np.float64)
    finite = values[np.isfinite(values)]
    low, high = confidence_interval(finite)
    return {"mean": float(finite.mean()) if finite.size else float("nan"),
            "std": float(finite.std(ddof=1)) if finite.size > 1 else 0.0,
            "ci_low": low, "ci_high": high, "n": int(values.size)}


@dataclass
class EvaluationResult:
    """What :func:`evaluate_policy` measured, episode by episode."""

    policy: str
    seed: int
    masked: bool
    metrics: dict[str, np.ndarray]
    """metric name -> (n_episodes,): kappa, t_mean, t_eff, coverage, avg_idleness, worst_idleness,
    illegal_moves, full_coverage_step, the stuck-proof weighted_idleness, reversal_share,
    longest_loop and stuck_steps (:func:`etnapatrol.problem.metrics.path_metrics`), and the return."""
    visit_counts: np.ndarray
    """(n_episodes, H, W) visits per cell."""
    final_interest: np.ndarray
    """(n_episodes, H, W) R = S * R_abs at the end of each episode (the heat maps of the thesis)."""
    paths: np.ndarray
    """(n_episodes, max_steps + 1, 2) the agent's (row, col) after each move, start included."""
    map_name: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def n_episodes(self) -> int:
        return len(self.metrics["kappa"])

    def summary(self) -> dict[str, dict[str, float]]:
        return {name: summarize(values) for name, values in self.metrics.items()}

    def best_episode(self, metric: str = "kappa") -> int:
        """Index of the best episode: the highest kappa (or return), the lowest T_eff or idleness."""
        values = self.metrics[metric]
        return int(np.argmin(values) if metric in LOWER_IS_BETTER else np.argmax(values))

    def table(self, metrics=("kappa", "t_mean", "t_eff", "illegal_moves")) -> str:
        """One line per metric: mean, std and the 95% interval."""
        lines = []
        for name, s in self.summary().items():
            if name in metrics:
                lines.append(f"{name:>14}  {s['mean']:9.3f} +- {s['std']:8.3f}   95% CI [{s['ci_low']:.3f}, {s['ci_high']:.3f}]")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"policy": self.policy, "seed": self.seed, "masked": self.masked, "map": self.map_name,
                "n_episodes": self.n_episodes, "summary": self.summary(),
                "episodes": {k: v.tolist() for k, v in self.metrics.items()}, **self.extra}

    def save(self, path: str | Path, atomic: bool = False) -> Path:
        """Write the summary and per-episode metrics as JSON, and the maps as ``.npz`` beside it
        (``atomic``: each through a temporary file renamed into place); :meth:`load` reads both."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(self.to_dict(), indent=2, default=float)
        maps = {"visit_counts": self.visit_counts, "final_interest": self.final_interest, "paths": self.paths}
        npz = path.with_suffix(".npz")
        if not atomic:
            path.write_text(text)
            np.savez_compressed(npz, **maps)
            return path
        with atomic_path(npz) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, **maps)
        with atomic_path(path) as tmp:  # the JSON last: its presence means the pair is whole
            tmp.write_text(text)
        return path

    @classmethod
    def load(cls, path: str | Path) -> "EvaluationResult":
        """The result :meth:`save` wrote (its JSON and the ``.npz`` beside it)."""
        path = Path(path)
        data = json.loads(path.read_text())
        with np.load(path.with_suffix(".npz")) as maps:
            visit_counts, final_interest, paths = maps["visit_counts"], maps["final_interest"], maps["paths"]
        known = {"policy", "seed", "masked", "map", "n_episodes", "summary", "episodes"}
        return cls(policy=data["policy"], seed=int(data["seed"]), masked=bool(data["masked"]),
                   metrics={k: np.asarray(v, dtype=float) for k, v in data["episodes"].items()},
                   visit_counts=visit_counts, final_interest=final_interest, paths=paths,
                   map_name=data.get("map", ""), extra={k: v for k, v in data.items() if k not in known})


def _policy_name(policy) -> str:
    return getattr(policy, "name", type(policy).__name__)


def evaluate_policy(policy, env: PatrolEnv, n_episodes: int = 20, seed: int = 0, masked: bool = False,
                    batched: bool | None = None, protocol: str | TestProtocol = "greedy",
                    epsilon: float | None = None, start: str | None = None) -> EvaluationResult:
    """Fly ``n_episodes`` episodes with ``policy`` under a test ``protocol`` and measure them (SPEC §3).

    Args:
        policy: anything with ``reset(env)`` and ``act(obs, env, action_mask=None)`` (baselines),
            or with an SB3-style batched ``predict(obs, deterministic=True, action_mask=None)``.
        env: the :class:`PatrolEnv` to evaluate on (its parameters, map and observation).
        masked: offer the policy the legal-move mask (agents then never move illegally); always
            on for a policy that masks by itself (``policy.masks_illegal``, an agent trained
            with ``mask_illegal=True``), and the result says so. A protocol's random moves are
            drawn from all 8 moves, masked or not (the thesis' ``take_action``).
        batched: evaluate all episodes at once in a vector env; default: when the policy has
            ``predict``. Both give the same result.
        protocol: ``"greedy"`` (the strict test), ``"thesis"`` (epsilon-greedy at the policy's
            final training epsilon), or a :class:`TestProtocol`; ``epsilon`` and ``start``
            override its epsilon and start reading (see :func:`get_protocol`).

    Episode ``i``'s random moves come from its own generator (``seed``, ``i``), so a result does
    not depend on ``batched``, and two policies tested with the same seed draw the same coins.
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes={n_episodes}: evaluate at least one episode")
    if not isinstance(env, PatrolEnv):
        env = getattr(env, "unwrapped", env)
        if not isinstance(env, PatrolEnv):
            raise TypeError("evaluate_policy needs an etnapatrol PatrolEnv (or a wrapper of one)")
    protocol = get_protocol(protocol, epsilon=epsilon, start=start)
    eps = protocol.resolve_epsilon(policy)
    if protocol.start is not None and protocol.start != env.params.start:
        env = PatrolEnv(**{**env.init_kwargs, "start": protocol.start})
    elif env.pool is not None:  # a pool env is tested on its own map (PatrolEnv's pool=)
        env = PatrolEnv(**env.init_kwargs)
    masked = bool(masked) or bool(getattr(policy, "masks_illegal", False))
    if batched is None:
        batched = hasattr(policy, "predict")
    coins = _Coins(n_episodes, seed, eps, env.action_space.n) if eps > 0 else None
    run = _evaluate_batched if batched else _evaluate_sequential
    result = run(policy, env, n_episodes, seed, masked, coins)
    result.extra.update(protocol=protocol.name, epsilon=eps, start=env.params.start)
    return result


class _Coins:
    """The protocol's random moves: episode ``i`` draws (explore?, move) from its own generator
    at every step, whether it explores or not, so batched and sequential tests draw alike."""

    def __init__(self, n_episodes: int, seed: int, epsilon: float, n_actions: int) -> None:
        self.epsilon, self.n_actions = float(epsilon), int(n_actions)
        self.rngs = [np.random.default_rng([int(seed), i, 0x7E57]) for i in range(n_episodes)]

    def apply(self, actions: np.ndarray, episodes: range | list[int]) -> np.ndarray:
        out = np.asarray(actions, dtype=np.int64).copy()
        for k, i in enumerate(episodes):
            explore, move = self.rngs[i].random() < self.epsilon, self.rngs[i].integers(self.n_actions)
            if explore:
                out[k] = move
        return out


def _evaluate_sequential(policy, env: PatrolEnv, n_episodes, seed, masked, coins) -> EvaluationResult:
    steps = env.params.max_steps
    logs, returns, visits, interest = [], np.zeros(n_episodes), [], []
    paths = np.zeros((n_episodes, steps + 1, 2), dtype=np.int16)
    for i in range(n_episodes):
        obs, _ = env.reset(seed=seed + i)
        policy.reset(env)
        paths[i, 0] = env.agent_cell
        for t in range(1, steps + 1):
            mask = env.action_masks() if masked else None
            action = policy.act(obs, env, action_mask=mask)
            if coins is not None:
                action = int(coins.apply(np.array([action]), [i])[0])
            obs, reward, terminated, truncated, _ = env.step(action)
            returns[i] += reward
            paths[i, t] = env.agent_cell
            if terminated or truncated:
                paths[i, t + 1:] = env.agent_cell
                break
        logs.append(env.dynamics.visit_log())
        visits.append(env.visit_counts())
        interest.append(env.relative_interest())
    log = {k: np.concatenate([lg[k] for lg in logs]) for k in logs[0]}
    return _result(policy, env, seed, masked, log, returns, np.stack(visits), np.stack(interest), paths)


def _evaluate_batched(policy, env: PatrolEnv, n_episodes, seed, masked, coins) -> EvaluationResult:
    venv = PatrolVectorEnv(n_episodes, **env.init_kwargs)
    d = venv.dynamics
    steps = env.params.max_steps
    obs, _ = venv.reset(seed=seed)
    returns = np.zeros(n_episodes)
    paths = np.zeros((n_episodes, steps + 1, 2), dtype=np.int16)
    paths[:, 0] = np.stack(np.divmod(d.positions, d.width), axis=1)
    running = np.ones(n_episodes, dtype=bool)
    for t in range(1, steps + 1):
        mask = venv.action_masks() if masked else None
        actions, _ = policy.predict(obs, deterministic=True, action_mask=mask)
        actions = np.asarray(actions, dtype=np.int64).reshape(n_episodes)
        if coins is not None:  # the running episodes draw, as they would one after the other
            live = np.flatnonzero(running)
            actions[live] = coins.apply(actions[live], live.tolist())
        # Finished episodes are frozen: step only the running ones (no autoreset here).
        rewards, illegal = d.step(actions, running)
        returns += np.where(running, rewards, 0.0)
        paths[:, t] = np.stack(np.divmod(d.positions, d.width), axis=1)
        if env.params.terminate_on_illegal:
            running &= ~illegal
        if not running.any():
            paths[:, t + 1:] = paths[:, t:t + 1]
            break
        obs = d.observe(venv.obs_kind, venv._obs).copy()
    return _result(policy, env, seed, masked, d.visit_log(), returns, d.visit_counts(),
                   d.relative_interest(), paths)


def _result(policy, env, seed, masked, log, returns, visits, interest, paths) -> EvaluationResult:
    shape = env.patrol_map.shape
    interest0, metric_mask = env.dynamics.interest0.reshape(shape), env.dynamics.metric_mask.reshape(shape)
    episodes = metrics_from_log(log, interest0, metric_mask)
    metrics = {name: np.array([getattr(m, name) for m in episodes], dtype=np.float64) for name in METRIC_NAMES}
    metrics.update(path_metrics(paths, interest0, metric_mask))
    metrics["return"] = returns
    return EvaluationResult(policy=_policy_name(policy), seed=seed, masked=masked, metrics=metrics,
                            visit_counts=visits, final_interest=interest, paths=paths,
                            map_name=env.patrol_map.name)


def interval_cell(stat: dict, digits: int = 1) -> str:
    """``mean [ci_low, ci_high]`` of a summary entry (``EvaluationResult.summary()[metric]``)."""
    return f"{stat['mean']:.{digits}f} [{stat['ci_low']:.{digits}f}, {stat['ci_high']:.{digits}f}]"


def record_flights(policy: Any, env: PatrolEnv, n_episodes: int, path: Path, note: str = "", /,
                   **fields: Any) -> dict:
    """Fly ``policy`` for ``n_episodes`` seeded episodes (seeds 0.., one after the other, so that
    the seconds of two records compare) and write its record to ``path``: ``fields``, the seconds
    an episode took, the machine, ``note`` (what ran beside) and the evaluation
    (``EvaluationResult.to_dict()``). Returns the record. What the flown-policy tables of
    ``scripts/`` (lookahead_table, rollout_table) read."""
    start = time.perf_counter()
    result = evaluate_policy(policy, env, n_episodes=n_episodes, seed=0, batched=False)
    record = {**fields, "seconds_per_episode": (time.perf_counter() - start) / n_episodes,
              "machine": f"{platform.node()} ({platform.machine()})", "note": note, **result.to_dict()}
    with atomic_path(Path(path)) as tmp:
        tmp.write_text(json.dumps(record, indent=1, default=float) + "\n")
    return record
