"""PAD: Perceive, Attend, and Drive — a closed-loop benchmark for learned motion planners.

``import pad_sim`` registers the Gymnasium id ``PAD-v0`` (idempotent, string entry point, so
spawned processes and Ray workers can re-register it) and the agent names. It imports neither
torch nor highway-env.
"""

from __future__ import annotations

import gymnasium

__version__ = "0.1.0"

ENV_ID = "PAD-v0"


def register() -> None:
    """Register PAD-v0 with Gymnasium if it is not registered yet."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="pad_sim.envs.pad_env:PadEnv")


register()

from pad_sim.agents import registry as _agent_registry  # noqa: E402,F401  (registers names)
