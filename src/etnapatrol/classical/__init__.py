"""The classical patrol policies, which the thesis lacks and the field's practice asks for.

- :mod:`~etnapatrol.classical.routing`: shortest 8-connected paths between cells (what the
  waypoint baselines and the planners fly along).
- :mod:`~etnapatrol.classical.tours`: shortest closed tours and balanced routes from OR-Tools'
  routing solver (what the ``tour`` baseline and the fleet strategies fly).
- :mod:`~etnapatrol.classical.baselines`: random legal walk, greedy, lawnmower, closed tour, and
  the :class:`~etnapatrol.classical.baselines.PatrolPolicy` interface every policy follows.
- :mod:`~etnapatrol.classical.planners`: the relevance-first planners.
- :mod:`~etnapatrol.classical.rollout`: the idleness planner, and rollout improvement over it on
  the real dynamics.
- :mod:`~etnapatrol.classical.scored`: the idleness planner's rule widened to six coefficients;
  learned ones come from :mod:`etnapatrol.runs.policy_search` (not in :data:`BASELINES`: a
  learned planner is flown from its search's file).

The registry of them all by name is here: :data:`BASELINES` and :func:`make_baseline` (what the
CLI, the study and the bounds of :mod:`etnapatrol.measures.optimum` list). A new classical policy
is a class with a ``name`` in one of the modules, added to :data:`BASELINES`.
"""

from __future__ import annotations

from .baselines import GreedyPolicy, LawnmowerPolicy, PatrolPolicy, RandomLegalWalk, TourPolicy
from .planners import RelevanceFirstPlanner, RevisitAwarePlanner
from .rollout import IdlenessPlanner, RolloutPlanner

__all__ = ["BASELINES", "make_baseline"]

#: Every classical policy by its ``name``, in the order the CLI and the study list them.
BASELINES: dict[str, type] = {cls.name: cls for cls in (
    RandomLegalWalk, GreedyPolicy, LawnmowerPolicy, TourPolicy, RelevanceFirstPlanner, RevisitAwarePlanner,
    IdlenessPlanner, RolloutPlanner)}


def make_baseline(name: str, **kwargs) -> PatrolPolicy:
    """A classical policy by name: ``random``, ``greedy``, ``lawnmower``, ``tour``, ``planner``,
    ``planner-revisit`` (see :mod:`etnapatrol.classical.planners`), ``planner-idleness`` or
    ``rollout`` (see :mod:`etnapatrol.classical.rollout`)."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}: choose one of {', '.join(BASELINES)}")
    return BASELINES[name](**kwargs)
