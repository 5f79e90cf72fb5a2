"""Deep Q-learning (thesis 3.5-3.6): the agent and what it is made of.

- :mod:`~etnapatrol.learning.config`: :class:`~etnapatrol.learning.config.DQNConfig` and the
  named presets (``dqn``, ``ddqn``, ``tuned``, ``appendix``, ``appendix-tuned``, ``patrol``).
- :mod:`~etnapatrol.learning.agent`: :class:`~etnapatrol.learning.agent.DQNAgent`, its learning
  loop, save and load, checkpoints.
- :mod:`~etnapatrol.learning.policy`: :class:`~etnapatrol.learning.policy.QPolicy`, the greedy
  policy of kept weights, and the masked greedy choice.
- :mod:`~etnapatrol.learning.collectors`: how the agent steps one env or a vector env.
- :mod:`~etnapatrol.learning.networks`, :mod:`~etnapatrol.learning.replay`,
  :mod:`~etnapatrol.learning.fused`, :mod:`~etnapatrol.learning.target_cache`: the Q-networks,
  the replay memory, the written-out gradient step and the target values kept per replay slot.

Imports only the problem (the mirror images of the moves); any Gymnasium env with a ``Box``
observation and ``Discrete`` actions can be learnt.
"""
