"""Training runs as data: a run is named by the hash of its config and lives in ``runs/<hash>/``.

- :mod:`~etnapatrol.runs.budgets`: :data:`~etnapatrol.runs.budgets.BUDGETS` (thesis, quick,
  smoke), the thesis' reward filter. A new named budget goes here.
- :mod:`~etnapatrol.runs.configjson`: the JSON form of configs (values, maps, dataclass fields).
- :mod:`~etnapatrol.runs.config`: :class:`~etnapatrol.runs.config.RunConfig`, its hash, the
  presets' env settings, budget scaling.
- :mod:`~etnapatrol.runs.store`: run folders and their files, locks, provenance,
  :class:`~etnapatrol.runs.store.Run`, :func:`~etnapatrol.runs.store.list_runs`.
- :mod:`~etnapatrol.runs.progress`: the progress bars of one run or a plan of runs.
- :mod:`~etnapatrol.runs.training`: :func:`~etnapatrol.runs.training.train`, the loop around
  ``DQNAgent.learn`` with its log, evaluations, checkpoints and resume.
- :mod:`~etnapatrol.runs.policy_search`: the scored planner's coefficients learned on the
  weighted idleness (:func:`~etnapatrol.runs.policy_search.search_coefficients`).
- :mod:`~etnapatrol.runs.executors`: :func:`~etnapatrol.runs.executors.train_many` behind a
  local or Ray executor.

A change to a field's name or default in a config changes every run's hash: see
``tests/test_run_hashes.py``.
"""
