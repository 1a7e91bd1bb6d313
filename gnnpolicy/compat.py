"""Every private attribute of torch and TorchRL that gnnpolicy reaches, in one place.

The public APIs offer no way to do these few things: read why a ``Trainer`` stopped, reach the
tensordict a ``Collector`` steps from, run one critic of ``TD3Loss``'s ensemble with its
detached parameters, tell a tensor under ``torch.vmap`` from a plain one, and read a loss's
optional mask keys. Each accessor checks that the attribute is
where TorchRL 0.15 and torch 2.x keep it and otherwise raises :class:`IncompatibleVersion`
naming it; ``tests/test_compat.py`` pins each one against the installed versions, so an upgrade
fails there, with that message, rather than somewhere in a run.

Nothing outside this module touches a private attribute of torch or TorchRL, with one
exception: ``GraphObservationNorm`` overrides ``nn.Module._apply`` (the one method that every
``.to()``, ``.cuda()`` and ``.double()`` goes through) to keep its statistics CPU float64
tensors; ``tests/test_compat.py`` pins that method too.
"""

from __future__ import annotations

from types import ModuleType

import torch

__all__ = [
    "IncompatibleVersion",
    "trainer_stop_reason",
    "collector_carrier",
    "detached_qvalue_params",
    "clear_loss_weakrefs",
    "is_vmapped",
    "loss_mask_keys",
    "inductor_config",
]


class IncompatibleVersion(RuntimeError):
    """A private attribute gnnpolicy relies on is not where the tested versions keep it."""


def _versions() -> str:
    import torchrl

    return f"torch {torch.__version__}, torchrl {torchrl.__version__}"


def _require(obj, name: str, what: str):
    if not hasattr(obj, name):
        raise IncompatibleVersion(
            f"{type(obj).__name__} has no {name!r} ({what}); gnnpolicy reaches it for this and was written "
            f"for TorchRL 0.15 and torch 2.x, found {_versions()}: update gnnpolicy/compat.py"
        )
    return getattr(obj, name)


def trainer_stop_reason(trainer) -> str | None:
    """Why ``trainer.train()`` returned early (a signal under ``trainer.stop_on_signal()``), or ``None``."""
    stopped = _require(trainer, "_stop_training", "whether a signal stopped the Trainer")
    return _require(trainer, "_stop_reason", "why the Trainer stopped") if stopped else None


def collector_carrier(collector):
    """The tensordict a one-process TorchRL ``Collector`` steps from next: the envs' last
    observations and the running episode returns, which an exact resume restores."""
    carrier = _require(collector, "_carrier", "the tensordict the Collector steps from next")
    if carrier is None or not hasattr(carrier, "batch_size"):
        raise IncompatibleVersion(f"Collector._carrier is {type(carrier).__name__}, not a tensordict ({_versions()})")
    return carrier


def detached_qvalue_params(loss):
    """``TD3Loss``'s Q-network parameters, detached, stacked over the ensemble (index 0: the first critic)."""
    return _require(loss, "_cached_detach_qvalue_network_params", "the Q networks' detached parameters")


def clear_loss_weakrefs(loss, tensordict, *names: str) -> None:
    """What a TorchRL loss does at the end of its own ``actor_loss``: drop the weak references its
    functional parameters leave in ``tensordict``."""
    _require(loss, "_clear_weakrefs", "the loss's weak-reference cleanup")(tensordict, *names)


def is_vmapped(tensor: torch.Tensor) -> bool:
    """Whether ``tensor`` is a functorch wrapper (inside ``torch.vmap`` or ``torch.func`` transforms)."""
    functorch = getattr(torch._C, "_functorch", None)
    check = getattr(functorch, "is_functorch_wrapped_tensor", None)
    if check is None:
        raise IncompatibleVersion(f"torch._C._functorch.is_functorch_wrapped_tensor is missing ({_versions()})")
    return check(tensor)


def loss_mask_keys(loss) -> tuple:
    """The mask entries a TorchRL loss reads when a batch has them (e.g. ``("collector", "mask")``);
    empty for a loss without them."""
    from torchrl.objectives import LossModule

    masks = getattr(loss, "_loss_mask_keys", None)
    if not callable(masks):
        if isinstance(loss, LossModule):  # every TorchRL 0.15 loss has it: it moved
            raise IncompatibleVersion(f"torchrl's LossModule has no '_loss_mask_keys' ({_versions()})")
        return ()
    return tuple(masks())


def inductor_config() -> ModuleType:
    """``torch._inductor.config``: Inductor's switches (``deterministic``)."""
    import torch._inductor.config as config

    if not hasattr(config, "deterministic"):
        raise IncompatibleVersion(f"torch._inductor.config has no 'deterministic' ({_versions()})")
    return config
