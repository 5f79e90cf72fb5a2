"""The patrol problem of the thesis (chapter 4): the area, its motion rules and its figures of merit.

- :mod:`~etnapatrol.problem.maps`: :class:`~etnapatrol.problem.maps.PatrolMap` and the named map
  folders under ``maps/``; reachability; the grid's place on the Earth.
- :mod:`~etnapatrol.problem.gridmap`: the OpenCV gridmap pipeline (thesis 4.1.1, eq. 4.1).
- :mod:`~etnapatrol.problem.dynamics`: the patrol dynamics, written once over a batch of envs.
- :mod:`~etnapatrol.problem.metrics`: kappa, T_mean, T_eff (eqs. 4.5-4.7), idleness and the
  stuck-proof measures, from a visit log or a path.
- :mod:`~etnapatrol.problem.env`: the Gymnasium env and the numpy-batched vector env.

The floor above the ground (:mod:`etnapatrol.files`): it imports no other part of the package.
"""
