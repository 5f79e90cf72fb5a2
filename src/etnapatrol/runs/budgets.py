"""Training budgets (SPEC §5): how long a run trains, and the thesis' reward filter.

:class:`Budget` names episodes x moves and the agent settings a short budget overrides;
:data:`BUDGETS` holds ``thesis`` (Table 4.2), ``quick`` and ``smoke``; :func:`filter_rewards` is
the thesis' exponential filter of the per-episode reward.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .configjson import jsonable

__all__ = [
    "Budget",
    "BUDGETS",
    "filter_rewards",
    "filter_step",
    "get_budget",
    "REFERENCE_EPISODES",
    "REWARD_FILTER_FACTOR",
    "SMOKE_BATCH_SIZE",
    "STUDY_CANDIDATES",
    "STUDY_CHOICE",
]


#: Episodes of the thesis' training (Table 4.2): budgets scale epsilon-decay against it.
REFERENCE_EPISODES = 1500


#: The thesis' exponential reward filter: ``f = 0.95 f + 0.05 r``, starting at the first reward.
REWARD_FILTER_FACTOR = 0.95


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
            pairs = tuple(sorted((str(k), jsonable(v, f"Budget.agent_overrides[{k}]")) for k, v in pairs))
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


def filter_rewards(rewards: Iterable[float], factor: float = REWARD_FILTER_FACTOR) -> np.ndarray:
    """The thesis' filtered episode reward: ``f_0 = r_0``, ``f_k = factor f_(k-1) + (1-factor) r_k``.

    This is the learning curve of the thesis' figures (its training loop, factor 0.95).
    """
    out = []
    filtered = None
    for r in rewards:
        filtered = filter_step(filtered, float(r), factor)
        out.append(filtered)
    return np.asarray(out, dtype=np.float64)


def filter_step(filtered: float | None, reward: float, factor: float = REWARD_FILTER_FACTOR) -> float:
    if filtered is None:
        return reward
    return factor * filtered + (1.0 - factor) * reward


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


#: The schedules tried for the ``study`` budget (issue 18): the cheapest whose tuned-arm outcome
#: (five seeds, under the chosen test protocol) falls inside the thesis-budget runs' 95% interval
#: becomes ``BUDGETS["study"]``. Each is named ``study``, so the chosen one's runs are the study's
#: own (same hash). ``scripts/study_budget.py`` trains and compares them; its table is
#: ``results/study_budget/README.md``. S1: 600 episodes (epsilon at its floor after the same
#: third of training as Table 5.2's 2e-3 over 1500), one gradient step every second move (90,000
#: steps, a fifth of the thesis'), fp32. No bf16: on a CPU without bf16 instructions (this
#: project's machine on 2026-12-18, an AMD EPYC without AVX-512 or AMX) a bf16 run of the tuned
#: DDQN trained at 7 moves a second against about 100 in fp32 beside it (`lscpu` names the flags:
#: look for avx512_bf16 or amx_bf16 before choosing bf16 anywhere). S0: half of S1 (300 episodes,
#: 45,000 gradient steps), the candidate for the issue's 15 minutes a run on one core, tried after
#: S1's first three seeds matched.
STUDY_CANDIDATES: dict[str, Budget] = {
    "S0": Budget("study", episodes=300, max_steps=300, agent_overrides={"replay_ratio": 0.5}),
    "S1": Budget("study", episodes=600, max_steps=300, agent_overrides={"replay_ratio": 0.5}),
    "S2": Budget("study", episodes=900, max_steps=300, agent_overrides={"replay_ratio": 0.5}),
}


#: The candidate the study trains at (``BUDGETS["study"]``), chosen by measurement
#: (results/study_budget/README.md, generated from the records): S1's five seeds fall inside the
#: thesis-budget runs' 95% interval on kappa, T_eff and weighted idleness under both protocols
#: from random starts; S0, half its cost, falls below it on kappa under every protocol and start
#: over four seeds (its fifth was not trained once four had missed). Neither trains in 15 minutes
#: here: the records give each run's wall time, measured beside other runs on the 2 cores.
STUDY_CHOICE = "S1"
BUDGETS["study"] = STUDY_CANDIDATES[STUDY_CHOICE]
