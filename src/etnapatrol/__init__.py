"""etnapatrol: deep reinforcement learning of UAV patrolling over rescue areas.

Importing the package registers the Gymnasium environment ``etnapatrol/Patrol-v0`` (with the
numpy-batched vector env as its ``vector_entry_point``).
"""

from __future__ import annotations

import gymnasium

from .problem.dynamics import ACTION_NAMES, PatrolParams
from .problem.env import PatrolEnv, PatrolVectorEnv
from .problem.maps import MapError, PatrolMap, list_maps, load_map

__version__ = "0.1.0"

__all__ = ["ACTION_NAMES", "MapError", "PatrolEnv", "PatrolMap", "PatrolParams", "PatrolVectorEnv",
           "list_maps", "load_map", "__version__"]

ENV_ID = "etnapatrol/Patrol-v0"
if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="etnapatrol.problem.env:PatrolEnv",
        vector_entry_point="etnapatrol.problem.env:PatrolVectorEnv",
    )
