"""Reinforcement learning on the navigation diagram: rewards (eqs 3, 7, 8), the gymnasium
environment ``OrrNav-v0``, PPO training with eq 10 (``train``), the DAgger warm start
(``imitation``) and DQN training (``dqn``). The networks they train live in
``orr_drake.policy``.

Importing this package registers ``OrrNav-v0``; the environment module itself (Drake,
the whole diagram) is imported only when the environment is made.
"""

from __future__ import annotations

import gymnasium

ENV_ID = "OrrNav-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="orr_drake.learning.env:OrrNavEnv")

__all__ = ["ENV_ID"]
