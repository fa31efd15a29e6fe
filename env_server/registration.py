"""Gymnasium registration of ``BoxPush-v0``, run when ``env_server`` is imported.

The ecosystem's convention (ale_py, minigrid, highway-env): importing the
package registers its environments, so both of these work::

    import env_server
    gymnasium.make("BoxPush-v0", scenario="close-2b4a-30")
    gymnasium.make("env_server:BoxPush-v0", scenario="close-2b4a-30")  # gymnasium imports env_server

Gymnasium 1.x reads no plugin entry points, so import time is the only hook.
Registering stores an id and an entry-point string: it imports Gymnasium's
registry (a few tens of milliseconds once numpy is loaded) but not the env
itself, so PettingZoo, Pillow and the numba kernels load only at ``make``.
"""

from __future__ import annotations

ENV_ID = "BoxPush-v0"
"""Gymnasium id of ``env_server.gym_env.BoxPushGymEnv``."""
ENTRY_POINT = "env_server.gym_env:BoxPushGymEnv"


def register_envs() -> None:
    """Register ``BoxPush-v0`` with Gymnasium; calling it again changes nothing (``import env_server`` already did)."""
    from gymnasium.envs.registration import register, registry

    if ENV_ID not in registry:
        register(id=ENV_ID, entry_point=ENTRY_POINT)
