"""Policy search for the scored planner's coefficients on the weighted idleness itself (issue 21).

The scored planner (:mod:`etnapatrol.classical.scored`) has six coefficients; at
:data:`~etnapatrol.classical.scored.HAND` it is the idleness planner. :func:`search_coefficients`
learns them by direct policy search (the cross-entropy method's use in reinforcement learning:
Szita and Lorincz 2006): SciPy's differential evolution over the coefficients, each candidate
scored by the mean weighted idleness of whole episodes flown from training starts, all in one
batch of the real dynamics. The hand coefficients seed the population, so the search starts
from the idleness planner. Nothing reads the reward law: the return it maximises is minus the
figure of merit.

Training starts are drawn from each map's start cells without the test's (the starts of
``evaluate_policy``'s seeds ``0 .. HELD_OUT - 1``), so the goal table's test is on held-out
starts. A search on several maps scores a candidate by its mean over them: a planner for an area
it never trained on.

With ``t_eff_weight`` (lambda) the search minimises ``WI + lambda * T_eff`` instead, and with
``min_kappa`` it pays for every point of mean kappa below that floor: one search per lambda traces
the front of the two figures within the family (``scripts/scorer_front.py``).

    from etnapatrol.runs.policy_search import search_coefficients, load_planner
    result = search_coefficients(["etna"], seed=0)
    result.save("etna_seed0.json"); planner = load_planner("etna_seed0.json")
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import differential_evolution

from ..classical.scored import HAND, CellScores, Coefficients, ScoredPlanner
from ..files import write_json_atomic
from ..problem.dynamics import PatrolDynamics
from ..problem.env import PatrolEnv

__all__ = ["BOUNDS", "HELD_OUT", "KAPPA_PENALTY", "SearchResult", "fly_metrics", "fly_weighted_idleness",
           "held_out_starts", "load_planner", "search_coefficients", "training_starts"]

#: The test's starts held out of training: those of evaluate_policy's seeds 0 .. HELD_OUT - 1.
HELD_OUT = 20
#: The search box of each coefficient (HAND lies inside).
BOUNDS: dict[str, tuple[float, float]] = {
    "weight": (0.0, 3.0), "arrive": (0.0, 2.0), "distance": (0.0, 3.0), "left": (-2.0, 2.0),
    "near": (-1.0, 2.0), "log_ell": (0.0, 2.5)}
FORMAT = "etnapatrol.scored-planner/1"
#: What the objective adds for each unit of mean kappa below ``min_kappa`` (in moves of idleness:
#: 0.01 of kappa short costs as much as 10 moves, more than any trade the figures offer).
KAPPA_PENALTY = 1000.0


def _env(map_spec, max_steps: int) -> PatrolEnv:
    if isinstance(map_spec, PatrolEnv):
        return map_spec
    return PatrolEnv(map=map_spec, obs="position", relevance="interest", max_steps=max_steps)


def held_out_starts(env: PatrolEnv, n: int = HELD_OUT) -> set[int]:
    """The flat start cells of evaluate_policy's episodes 0 .. n - 1 on ``env``."""
    probe = PatrolEnv(**env.init_kwargs)
    starts = set()
    for i in range(n):
        probe.reset(seed=i)
        starts.add(int(probe.dynamics.positions[0]))
    return starts


def training_starts(env: PatrolEnv, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` start cells drawn (with replacement) from ``env``'s start cells without the held-out ones."""
    held = held_out_starts(env)
    pool = np.array([c for c in env.dynamics.start_cells if int(c) not in held])
    if len(pool) == 0:
        raise ValueError(f"map {env.patrol_map.name!r}: every start cell is one of the test's {HELD_OUT}; "
                         f"a map this small has no start left to train on")
    return rng.choice(pool, size=n)


def fly_metrics(env: PatrolEnv, coefficients: Coefficients, starts: np.ndarray) -> dict[str, np.ndarray]:
    """Whole episodes from each of ``starts``, the scored planner flying all of them in one batch:
    ``{"weighted_idleness", "kappa", "t_eff"}``, each (len(starts),), the metrics of
    :func:`etnapatrol.problem.metrics.path_metrics` (T_eff: eq. 4.7, from the dynamics' running
    metrics)."""
    base = env.dynamics
    dynamics = PatrolDynamics(base.map, base.params, len(starts), base.relevance)
    dynamics.reset(np.arange(len(starts)), np.asarray(starts, dtype=np.int64))
    rule = CellScores(dynamics, coefficients)
    total = rule.fly(dynamics, base.params.max_steps)  # one compiled call, the moves of rule.moves
    running = dynamics.running_metrics()
    return {"weighted_idleness": total / base.params.max_steps / rule.weight.sum(),
            "kappa": running[:, 0].copy(), "t_eff": running[:, 2].copy()}


def fly_weighted_idleness(env: PatrolEnv, coefficients: Coefficients, starts: np.ndarray) -> np.ndarray:
    """(len(starts),) the weighted idleness of a whole episode from each start (:func:`fly_metrics`)."""
    return fly_metrics(env, coefficients, starts)["weighted_idleness"]


@dataclass
class SearchResult:
    """A search's coefficients and how they were found."""

    coefficients: Coefficients
    maps: list[str]
    seed: int
    training_wi: float       # the coefficients' mean weighted idleness on the training starts
    hand_training_wi: float  # the idleness planner's, on the same starts
    n_starts: int
    generations: int
    evaluations: int
    seconds: float
    history: list[float] = field(default_factory=list)  # best objective after each generation
    t_eff_weight: float = 0.0  # lambda of the objective WI + lambda T_eff (0: the weighted idleness)
    min_kappa: float | None = None  # the mean kappa below which the objective pays KAPPA_PENALTY
    training_t_eff: float | None = None  # the coefficients' mean T_eff on the training starts
    training_kappa: float | None = None  # and their mean kappa

    def planner(self) -> ScoredPlanner:
        return ScoredPlanner(self.coefficients, name="planner-learned")

    def to_dict(self) -> dict:
        return {"format": FORMAT, "coefficients": self.coefficients.to_dict(),
                **{k: v for k, v in self.__dict__.items() if k != "coefficients"}}

    def save(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, self.to_dict())
        return path

    @classmethod
    def load(cls, path) -> "SearchResult":
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such scored-planner file (make one with "
                                    f"scripts/scorer_table.py --measure or search_coefficients(...).save)")
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise ValueError(f"{path}: not a readable scored-planner file ({err}); search again") from err
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"{path}: not a scored-planner file (its format is "
                             f"{data.get('format') if isinstance(data, dict) else None!r}, not {FORMAT!r})")
        data = dict(data)
        data.pop("format")
        try:
            return cls(coefficients=Coefficients.from_dict(data.pop("coefficients")), **data)
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{path}: a damaged scored-planner file ({err}); search again") from None


def load_planner(path) -> ScoredPlanner:
    """The learned planner of a saved search (``planner-learned``)."""
    return SearchResult.load(path).planner()


def search_coefficients(maps, seed: int = 0, n_starts: int = 16, generations: int = 20, popsize: int = 4,
                        max_steps: int = 300, t_eff_weight: float = 0.0,
                        min_kappa: float | None = None) -> SearchResult:
    """Learn the scored planner's coefficients on ``maps`` (names, gridmap folders or envs).

    Args:
        n_starts: training starts per map (drawn once, so every candidate flies the same ones).
        generations: differential evolution's generations; ``popsize`` times 6 candidates each.
        max_steps: the episode's moves (300, the goal table's).
        t_eff_weight: lambda >= 0; the search minimises the mean of ``WI + lambda * T_eff``.
        min_kappa: if given (0 to 1), each point of mean kappa below it adds
            :data:`KAPPA_PENALTY` times the shortfall to a map's objective.

    Deterministic for a seed (the training starts and the search draw from it). The result's
    ``training_wi``, ``training_t_eff`` and ``training_kappa`` are the found coefficients' own.
    """
    if isinstance(maps, (str, Path, PatrolEnv)):
        maps = [maps]
    if not maps:
        raise ValueError("search_coefficients: name at least one map to train on")
    for name, value in (("n_starts", n_starts), ("generations", generations), ("popsize", popsize)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name}={value!r}: use a whole number >= 1")
    if isinstance(t_eff_weight, bool) or not isinstance(t_eff_weight, (int, float)) or not 0 <= t_eff_weight < np.inf:
        raise ValueError(f"t_eff_weight={t_eff_weight!r}: use a finite number >= 0 (0: the weighted idleness alone)")
    if min_kappa is not None and (isinstance(min_kappa, bool) or not isinstance(min_kappa, (int, float))
                                  or not 0 <= min_kappa <= 1):
        raise ValueError(f"min_kappa={min_kappa!r}: use a number from 0 to 1, or None for no floor")
    rng = np.random.default_rng(seed)
    envs = [_env(m, max_steps) for m in maps]
    starts = [training_starts(env, n_starts, rng) for env in envs]
    evaluations = 0

    def flown(vector: np.ndarray) -> list[dict[str, float]]:
        coefficients = Coefficients.from_vector(vector)
        return [{k: float(v.mean()) for k, v in fly_metrics(env, coefficients, s).items()}
                for env, s in zip(envs, starts)]

    def score(metrics: dict[str, float]) -> float:
        value = metrics["weighted_idleness"]
        if t_eff_weight:
            value += t_eff_weight * metrics["t_eff"]
        if min_kappa is not None:
            value += KAPPA_PENALTY * max(0.0, min_kappa - metrics["kappa"])
        return value

    def objective(vector: np.ndarray) -> float:
        nonlocal evaluations
        evaluations += 1
        return float(np.mean([score(m) for m in flown(vector)]))

    history: list[float] = []
    names = list(BOUNDS)
    begin = time.perf_counter()
    result = differential_evolution(
        objective, [BOUNDS[n] for n in names], x0=HAND.vector(), seed=int(seed), maxiter=int(generations),
        popsize=int(popsize), polish=False, tol=0.0, updating="deferred",
        callback=lambda intermediate_result: history.append(float(intermediate_result.fun)))
    seconds = time.perf_counter() - begin
    found = flown(result.x)
    hand = float(np.mean([m["weighted_idleness"] for m in flown(HAND.vector())]))
    return SearchResult(coefficients=Coefficients.from_vector(result.x),
                        maps=[env.patrol_map.name for env in envs], seed=int(seed),
                        training_wi=float(np.mean([m["weighted_idleness"] for m in found])),
                        hand_training_wi=hand, n_starts=int(n_starts),
                        generations=int(result.nit), evaluations=evaluations, seconds=seconds,
                        history=history, t_eff_weight=float(t_eff_weight),
                        min_kappa=None if min_kappa is None else float(min_kappa),
                        training_t_eff=float(np.mean([m["t_eff"] for m in found])),
                        training_kappa=float(np.mean([m["kappa"] for m in found])))
