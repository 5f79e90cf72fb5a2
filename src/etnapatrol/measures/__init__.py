"""How well a policy patrols: seeded evaluation and the exact optimum.

- :mod:`~etnapatrol.measures.evaluation`: :func:`~etnapatrol.measures.evaluation.evaluate_policy`
  (N seeded episodes, per-episode metrics, visit and relevance maps, mean, std and 95% CI).
  New evaluation protocols go here.
- :mod:`~etnapatrol.measures.optimum`: the exact optimum of each figure of merit on small maps,
  ratios to it, provable lower bounds and the best-known anchor.

The metrics themselves are part of the problem (:mod:`etnapatrol.problem.metrics`).
"""
