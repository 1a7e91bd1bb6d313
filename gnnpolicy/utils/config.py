"""Hydra-style ``key=value`` overrides of a dataclass config (OmegaConf, as Hydra uses)."""

from __future__ import annotations

from collections.abc import Sequence

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

__all__ = ["parse_overrides", "flat_keys"]


def flat_keys(cfg: DictConfig, prefix: str = "") -> list[str]:
    """All dotted leaf keys of a config: ``["env.legs", "env.num_envs", ...]``."""
    keys = []
    for key, value in cfg.items():
        name = f"{prefix}{key}"
        keys += flat_keys(value, f"{name}.") if isinstance(value, DictConfig) else [name]
    return keys


def parse_overrides(defaults, argv: Sequence[str]) -> DictConfig:
    """Merge ``key=value`` overrides into a structured (dataclass) config.

    Values are typed by the dataclass: ``collector.total_frames=1e6`` is an error,
    ``collector.total_frames=1000000`` is not. Unknown keys and badly typed values raise a
    ``ValueError`` that lists what is allowed.

    Example:
        >>> from dataclasses import dataclass, field
        >>> @dataclass
        ... class Env:
        ...     legs: int = 6
        >>> @dataclass
        ... class Config:
        ...     env: Env = field(default_factory=Env)
        ...     seed: int = 0
        >>> parse_overrides(Config, ["env.legs=8"]).env.legs
        8
    """
    cfg = OmegaConf.structured(defaults)
    OmegaConf.set_struct(cfg, True)
    for arg in argv:
        if "=" not in arg or arg.startswith("="):
            raise ValueError(f"overrides are key=value, got {arg!r}; keys: {', '.join(flat_keys(cfg))}")
    try:
        return OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(argv)))
    except ConfigKeyError as err:
        raise ValueError(
            f"unknown override key {err.full_key!r}; allowed keys: {', '.join(flat_keys(cfg))}"
        ) from None
    except OmegaConfBaseException as err:
        raise ValueError(f"bad override value for {err.full_key!r}: {err.msg}") from None
