"""Registers the Gymnasium id ``"jaxplan/Traffic-v0"`` (run by ``import jaxplan``).

Only the id and the entry-point strings: nothing here imports JAX or the environment, so
``import jaxplan`` stays cheap; ``gymnasium.make`` / ``make_vec`` import
:mod:`jaxplan.sim.gym_env` when called. Without gymnasium installed this does nothing.
"""

from __future__ import annotations

import importlib.util

__all__ = ["ENV_ID", "register"]

ENV_ID = "jaxplan/Traffic-v0"


def register() -> bool:
    """Registers :data:`ENV_ID` once; returns whether gymnasium is installed."""
    if importlib.util.find_spec("gymnasium") is None:
        return False
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="jaxplan.sim.gym_env:GymTrafficEnv",
            vector_entry_point="jaxplan.sim.gym_env:VectorTrafficEnv",
        )
    return True
