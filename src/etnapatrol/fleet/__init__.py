"""A fleet: several drones patrol one area together (issue 20).

* :class:`FleetEnv` (PettingZoo ``ParallelEnv``) and :class:`FleetVectorEnv` (Gymnasium
  ``VectorEnv``, one row a drone): N drones sharing one S and R_abs, on the single env's dynamics
  (:mod:`etnapatrol.fleet.dynamics`).
* :mod:`etnapatrol.fleet.metrics`: kappa, T_eff and weighted idleness over joint visits, and
  every drone's path figures.
* :mod:`etnapatrol.fleet.strategies`: the classical fleet strategies (cyclic, partition,
  relevance-first planner with reservations), routed with OR-Tools (:mod:`etnapatrol.classical.tours`).
* :mod:`etnapatrol.fleet.evaluation`: :func:`evaluate_fleet` and the fleet table.
"""

from .dynamics import SAME_CELL_RULES, FleetDynamics
from .env import FleetEnv, FleetVectorEnv
from .evaluation import FleetEvaluationResult, SharedPolicy, evaluate_fleet, fleet_table, format_fleet_table
from .metrics import fleet_metrics, joint_weighted_idleness
from .strategies import FLEET_STRATEGIES, make_fleet_strategy

__all__ = ["FLEET_STRATEGIES", "FleetDynamics", "FleetEnv", "FleetEvaluationResult", "FleetVectorEnv",
           "SAME_CELL_RULES", "SharedPolicy", "evaluate_fleet", "fleet_metrics", "fleet_table",
           "format_fleet_table", "joint_weighted_idleness", "make_fleet_strategy"]
