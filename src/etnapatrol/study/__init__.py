"""The study: which runs each notebook trains, the figure registry and the thesis' own numbers.

The notebooks under ``notebooks/`` hold no logic of their own; they call this package (and
:mod:`etnapatrol.plotting`) so that everything they do is reachable from a test. Every name of
its modules is re-exported here (``from etnapatrol import study; study.setup(...)``); each
module has one job:

- :mod:`~etnapatrol.study.figures`: the figure registry. :data:`FIGURES` maps a figure id of the
  thesis (``"4.1"``, ``"4.3"`` to ``"4.6"``, ``"5.1"`` to ``"5.34"``, ``"table5.1"``,
  ``"table5.2"``, plus the ``"beyond.*"`` figures the thesis does not have) to a
  :class:`FigureSpec`: a stable file name, the notebook that makes it, the caption and the
  thesis' own reported value where it gives one.
- :mod:`~etnapatrol.study.records`: what each notebook made, in
  ``results/records/<notebook>.json`` (which :mod:`etnapatrol.study.reproduce` merges into
  ``results/manifest.json``), and the thesis-vs-ours comparison of each record.
- :mod:`~etnapatrol.study.run_records`: the compact record of each finished run under
  ``results/records/runs/<hash>/`` (its config, CSVs and the results of its weights the figures
  need), from which the figures render without ``runs/`` and which ``reproduce`` does not train again.
- :mod:`~etnapatrol.study.experiments`: :data:`EXPERIMENTS` names every training run of the
  study (:class:`Experiment`, one :class:`~etnapatrol.runs.config.RunConfig` per seed);
  :data:`NOTEBOOK_EXPERIMENTS` lists those each notebook needs, and :data:`SWEEPS` the
  one-parameter-at-a-time studies of thesis 5.4.
- :mod:`~etnapatrol.study.context`: :func:`setup` opens a :class:`StudyContext` (budget, seeds,
  folders, workers); its :meth:`StudyContext.publish` saves a figure under its registry name and
  records it with the thesis-vs-ours numbers.
- :mod:`~etnapatrol.study.map_views`: notebook 01's gridmap pipeline run again (static or with
  widgets) and its manual walk.
- :mod:`~etnapatrol.study.analysis`: the evaluations and numbers behind the thesis' figures.
- :mod:`~etnapatrol.study.beyond`: notebook 06's analyses beyond the thesis (classical
  baselines, the stuck drone, the blind row, the reward laws, the training cost).
- :mod:`~etnapatrol.study.sb3`: the Stable-Baselines3 comparison of notebook 06.
- :mod:`~etnapatrol.study.trends`: the thesis' chapter-5 numbers and trends as tests over seeds.
- :mod:`~etnapatrol.study.readings`: which reading of the thesis (text or appendix settings, test
  protocol, start cell) comes closest to its numbers.
- :mod:`~etnapatrol.study.fleet`: notebook 07's fleet study (the classical fleet strategies at
  every fleet size, the learned fleet from its run records).
- :mod:`~etnapatrol.study.costs`: what a study run costs, from the records (its cost class and
  the recorded wall times by class).

Runs are shared between notebooks through the run cache (:func:`etnapatrol.runs.executors.train_many`):
the nominal DDQN of notebook 03 is the nominal point of every sweep of notebook 04, the tuned
DDQN on Etna of 04 is the Etna side of 05 and seed 0 of 06.
"""

from __future__ import annotations

from . import analysis, beyond, context, costs, experiments, figures, fleet, map_views, readings, records, run_records, sb3, trends
from .analysis import *  # noqa: F403
from .beyond import *  # noqa: F403
from .context import *  # noqa: F403
from .costs import *  # noqa: F403
from .experiments import *  # noqa: F403
from .figures import *  # noqa: F403
from .fleet import *  # noqa: F403
from .map_views import *  # noqa: F403
from .records import *  # noqa: F403
from .run_records import *  # noqa: F403
from .readings import *  # noqa: F403
from .sb3 import *  # noqa: F403
from .trends import *  # noqa: F403

__all__ = [*figures.__all__, *records.__all__, *run_records.__all__, *experiments.__all__, *context.__all__, *map_views.__all__,
           *analysis.__all__, *beyond.__all__, *sb3.__all__, *trends.__all__, *readings.__all__, *costs.__all__,
           *fleet.__all__]
