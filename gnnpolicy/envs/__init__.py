"""Robots and tasks: NerveNet's Centipede-N and the batched TorchRL environment."""

from gymnasium.envs.registration import register, registry

from gnnpolicy.envs.centipede import CP_DISABLED_LEGS, CentipedeEnv
from gnnpolicy.envs.centipede_xml import centipede_xml

__all__ = [
    "CentipedeEnv",
    "CP_DISABLED_LEGS",
    "centipede_xml",
    "CENTIPEDE_LEGS",
    "CP_CENTIPEDE_LEGS",
    "register_envs",
]

#: Leg counts registered as ``gnnpolicy/Centipede-N-v0``.
CENTIPEDE_LEGS = (4, 6, 8, 10, 12, 14, 20, 30, 40)
#: Leg counts registered as ``gnnpolicy/CpCentipede-N-v0`` (the two back legs disabled).
CP_CENTIPEDE_LEGS = (6, 8, 10, 12, 14)

_ENTRY_POINT = "gnnpolicy.envs.centipede:CentipedeEnv"
_COMMON = {"entry_point": _ENTRY_POINT, "max_episode_steps": 1000, "reward_threshold": 6000.0}


def register_envs() -> None:
    """Register the Centipede environments with Gymnasium (idempotent).

    ``gnnpolicy/Centipede-v0`` takes any leg count: ``gym.make("gnnpolicy/Centipede-v0",
    num_legs=7, disabled_legs=(2,))``.
    """
    if "gnnpolicy/Centipede-v0" in registry:
        return
    register(id="gnnpolicy/Centipede-v0", **_COMMON)
    for n in CENTIPEDE_LEGS:
        register(id=f"gnnpolicy/Centipede-{n}-v0", kwargs={"num_legs": n}, **_COMMON)
    for n in CP_CENTIPEDE_LEGS:
        register(
            id=f"gnnpolicy/CpCentipede-{n}-v0",
            kwargs={"num_legs": n, "disabled_legs": CP_DISABLED_LEGS},
            **_COMMON,
        )


register_envs()
