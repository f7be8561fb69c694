"""Gymnasium environments of the graindrill tasks (``pip install "graindrill[gym]"``).

Importing this module registers, for ``gymnasium.make``, one id per domain and grain model::

    graindrill/Drill-rft-v0   graindrill/Drill-dem-v0
    graindrill/Steer-rft-v0   graindrill/Steer-dem-v0
    graindrill/Survey-rft-v0  graindrill/Survey-dem-v0

Each is a :class:`~graindrill.gym.env.GrainDrillEnv`: a ``gymnasium.Env`` over the dm-control
task of :mod:`graindrill.tasks` (same physics, observations, rewards and time limits), with a
normalised float32 action space ``[-1, 1]^5`` mapped linearly onto the motors' speed range
(``normalize_actions=False``: rad/s, as dm_env) and ``render_mode="rgb_array"``. See docs/gym.md.

    import gymnasium as gym
    import graindrill.gym  # noqa: F401  (registers the ids)

    env = gym.make("graindrill/Drill-rft-v0", render_mode="rgb_array")
"""

from __future__ import annotations

import gymnasium

from graindrill.gym.env import GrainDrillEnv

DOMAINS = ("drill", "steer", "survey")
GRAINS = ("rft", "dem")
#: id -> (domain, grain)
ENV_IDS = {f"graindrill/{d.capitalize()}-{g}-v0": (d, g) for d in DOMAINS for g in GRAINS}


def register() -> None:
    """Register every id of :data:`ENV_IDS` (done on import; again is harmless)."""
    for env_id, (domain, grain) in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(id=env_id, entry_point="graindrill.gym.env:GrainDrillEnv",
                           kwargs={"domain": domain, "grain": grain}, disable_env_checker=False)


register()

__all__ = ["ENV_IDS", "GrainDrillEnv", "register"]
