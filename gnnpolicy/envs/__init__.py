"""Robots and tasks as environments: NerveNet's Centipede-N and the reaching arms of CNN-GN as
Gymnasium MuJoCo envs, and :class:`~gnnpolicy.envs.batched.BatchedMujocoEnv`, the batched TorchRL env.

Importing this package registers the Gymnasium ids and loads neither MuJoCo nor torch: the env
classes load on first use, so a script can still choose ``MUJOCO_GL`` after ``import gnnpolicy``.
"""

import importlib as _importlib

from gymnasium.envs.registration import register, registry

from gnnpolicy.robots.centipede_xml import CP_DISABLED_LEGS

__all__ = ["CentipedeEnv", "CP_DISABLED_LEGS", "CENTIPEDE_LEGS", "register_envs"]

#: Leg counts registered as ``gnnpolicy/Centipede-N-v0`` and ``gnnpolicy/CpCentipede-N-v0``
#: (the two back legs disabled); ``gnnpolicy/Centipede-v0`` takes any other ``num_legs >= 4``.
CENTIPEDE_LEGS = range(4, 41)
# Ids of robots too small to build are registered too, so that gym.make answers them with the
# robot's own error ("num_legs must be an integer >= 4") instead of a near-miss suggestion.
_TOO_FEW_LEGS = range(1, 4)

_ENTRY_POINT = "gnnpolicy.envs.centipede:CentipedeEnv"
_COMMON = {"entry_point": _ENTRY_POINT, "max_episode_steps": 1000, "reward_threshold": 6000.0}


_REACH = {  # id: (entry point, time limit)
    "gnnpolicy/PlanarReach-v0": ("gnnpolicy.envs.reach:PlanarReachEnv", 300),
    "gnnpolicy/ArmReach-v0": ("gnnpolicy.envs.reach:ArmReachEnv", 500),
}


def register_envs() -> None:
    """Register the Centipede environments with Gymnasium (idempotent).

    ``gnnpolicy/Centipede-v0`` takes any leg count: ``gym.make("gnnpolicy/Centipede-v0",
    num_legs=7, disabled_legs=(2,))``.
    """
    if "gnnpolicy/Centipede-v0" in registry:
        return
    for env_id, (entry_point, steps) in _REACH.items():
        register(id=env_id, entry_point=entry_point, max_episode_steps=steps)
    register(id="gnnpolicy/Centipede-v0", **_COMMON)
    for n in (*_TOO_FEW_LEGS, *CENTIPEDE_LEGS):
        register(id=f"gnnpolicy/Centipede-{n}-v0", kwargs={"num_legs": n}, **_COMMON)
        register(
            id=f"gnnpolicy/CpCentipede-{n}-v0",
            kwargs={"num_legs": n, "disabled_legs": CP_DISABLED_LEGS},
            **_COMMON,
        )


def __getattr__(name: str):
    if name == "CentipedeEnv":
        return _importlib.import_module("gnnpolicy.envs.centipede").CentipedeEnv
    raise AttributeError(f"module 'gnnpolicy.envs' has no attribute {name!r}")


register_envs()
