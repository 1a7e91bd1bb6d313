"""One gradient step of a TorchRL loss, eager or compiled as a whole (forward and its backward)."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, nullcontext

import torch
from tensordict import TensorDictBase

from gnnpolicy.training.precision import autocast


class GradientStep:
    """Loss forward, sum of ``loss_keys``, backward, gradient clip and optimiser step on a batch.

    With ``compile=True`` the loss forward is one ``torch.compile``d graph and its backward the
    graph AOTAutograd derives from it (as in TorchRL's LeanRL scripts): the GGNN's many small
    element-wise kernels are fused (the speed-up is on the results page). The first call
    compiles, much faster when torch's compile cache already holds the kernels; batches of one
    size do not recompile. Dynamo traces the loss's Python on every compile, cache
    or not: a TorchRL loss built with ``functional=False`` (where it allows it, as ``ClipPPOLoss``
    does) spares it the parameter swaps.

    The compiled step is compiled and run with torch's deterministic algorithms
    (:func:`deterministic_algorithms`): otherwise Inductor writes the backward of an index (the
    actuators' gather, an embedding) as a parallel scatter of atomic adds, whose float sums come
    out in another order from run to run, and two runs of one seed part within their first
    iterations. The eager step is repeatable as it is. Both were checked on the CPU only.

    Args:
        loss_module: a TorchRL loss (``ClipPPOLoss``, ...), or any callable of the batch, whose
            output (a TensorDict or a dict) holds ``loss_keys``.
        optimizer: steps ``loss_module``'s parameters.
        loss_keys: the loss terms summed into the objective; each must be in the loss's output.
        optional_keys: terms summed when the output has them (``loss_entropy``, which
            ``ClipPPOLoss`` writes only with an entropy bonus).
        report_keys: further output entries returned, detached (``kl_approx``, ``clip_fraction``).
        max_grad_norm: the gradient norm clip; ``None`` for none.
        compile: compile the loss forward and backward.
        params: the parameters this step trains (default: all of ``optimizer``'s). The others'
            gradients are set to ``None`` after the backward, so that the optimiser skips them
            and keeps no state for them (a compiled backward gives unused parameters zero
            gradients, on which Adam would still count steps).
        autocast_dtype: run the loss forward under ``torch.autocast`` in this dtype (``torch.bfloat16``:
            :mod:`~gnnpolicy.training.precision`), on the device of the optimiser's parameters;
            ``None``: float32. The loss terms come back as float32.

    Returns (of a call): a dict of the detached loss terms, the ``report_keys`` and ``grad_norm``
    (the gradients' norm before any clip).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> class Square(torch.nn.Module):
        ...     def __init__(self):
        ...         super().__init__()
        ...         self.w = torch.nn.Parameter(torch.ones(3))
        ...     def forward(self, td):
        ...         return TensorDict({"loss": (self.w * td["x"]).pow(2).sum()})
        >>> loss = Square()
        >>> step = GradientStep(loss, torch.optim.SGD(loss.parameters(), lr=0.1), ["loss"])
        >>> out = step(TensorDict({"x": torch.ones(3)}))
        >>> round(out["loss"].item(), 3), round(loss.w[0].item(), 3)
        (3.0, 0.8)
    """

    def __init__(
        self,
        loss_module: Callable[[TensorDictBase], TensorDictBase | dict],
        optimizer: torch.optim.Optimizer,
        loss_keys: Sequence[str],
        report_keys: Sequence[str] = (),
        *,
        optional_keys: Sequence[str] = (),
        max_grad_norm: float | None = None,
        compile: bool = False,
        params: Sequence[torch.nn.Parameter] | None = None,
        autocast_dtype: torch.dtype | None = None,
    ):
        self.loss_module = loss_module
        self.optimizer = optimizer
        self.loss_keys = tuple(loss_keys)
        self.optional_keys = tuple(optional_keys)
        self.report_keys = tuple(report_keys)
        self.max_grad_norm = max_grad_norm
        self.compiled = compile
        every = [p for group in optimizer.param_groups for p in group["params"]]
        self._params = every if params is None else list(params)
        trained = {id(p) for p in self._params}
        if not trained <= {id(p) for p in every}:
            raise ValueError("params: every parameter this step trains must be one of the optimizer's")
        self._held = [p for p in every if id(p) not in trained]
        self.autocast_dtype = autocast_dtype
        self._device = every[0].device if every else torch.device("cpu")
        # The backward is called outside the compiled function: ``Tensor.backward`` inside it is a
        # graph break, on which Dynamo traces the whole loss a second time. AOTAutograd compiles
        # the backward graph of the forward either way.
        self._objective: Callable = torch.compile(self._losses) if compile else self._losses

    def _losses(self, batch: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        with autocast(self.autocast_dtype, self._device):
            out = self.loss_module(batch)
        missing = [key for key in (*self.loss_keys, *self.report_keys) if key not in out.keys()]
        if missing:
            raise KeyError(f"the loss wrote no {missing}; it wrote {sorted(out.keys())}")
        terms = {key: out[key] for key in self.loss_keys}
        terms |= {key: out[key] for key in self.optional_keys if key in out.keys()}
        if not terms:
            raise KeyError(f"the loss wrote none of {[*self.loss_keys, *self.optional_keys]}; it wrote {sorted(out.keys())}")
        shaped = {key: tuple(value.shape) for key, value in terms.items() if value.numel() != 1}
        if shaped:
            raise ValueError(f"each loss term must be a single value; {shaped} are not (reduce them in the loss)")
        # stack-then-sum: Dynamo (torch 2.16) returned the builtin ``sum`` of a single term without
        # its grad_fn when the term's detached copy is returned beside it.
        objective = torch.stack([value.reshape(()).float() for value in terms.values()]).sum()
        return objective, {key: value.detach().float() for key, value in terms.items()} | {
            key: _as_float32(out[key].detach()) for key in self.report_keys}

    def __call__(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        self.optimizer.zero_grad(set_to_none=True)
        with deterministic_algorithms() if self.compiled else nullcontext():
            objective, out = self._objective(batch)
            objective.backward()
        for p in self._held:
            p.grad = None
        if self.max_grad_norm is not None:
            out["grad_norm"] = torch.nn.utils.clip_grad_norm_(self._params, self.max_grad_norm).detach()
        else:
            out["grad_norm"] = torch.nn.utils.get_total_norm([p.grad for p in self._params if p.grad is not None]).detach()
        self.optimizer.step()
        return out


def _as_float32(value: torch.Tensor) -> torch.Tensor:
    return value.float() if value.is_floating_point() else value


@contextmanager
def deterministic_algorithms() -> Iterator[None]:
    """Torch's deterministic algorithms inside the block (``warn_only``, unless they were on
    without it: an op without one warns), without filling new tensors with NaN; the settings
    before are restored after it.

    What ``torch.compile`` compiles inside the block uses them: Inductor falls back to ATen's
    deterministic kernels for a scatter instead of writing parallel atomic adds. Inductor's own
    deterministic mode, which ``torch.use_deterministic_algorithms`` also switches, is left as it
    was (it refuses the benchmarking of GPU autotuning). Checked on the CPU only: on CUDA, with
    Inductor's own mode off, some of its choices are still made by timing in each process (matrix
    padding, some reduction splits), which can change the sums.

    Example:
        >>> import torch
        >>> with deterministic_algorithms():
        ...     torch.are_deterministic_algorithms_enabled()
        True
        >>> torch.are_deterministic_algorithms_enabled()
        False
    """
    from gnnpolicy.compat import inductor_config as _inductor_config

    inductor_config = _inductor_config()
    enabled, warn_only = torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled()
    inductor, fill = inductor_config.deterministic, torch.utils.deterministic.fill_uninitialized_memory
    try:
        torch.use_deterministic_algorithms(True, warn_only=warn_only if enabled else True)
        inductor_config.deterministic = inductor
        torch.utils.deterministic.fill_uninitialized_memory = False
        yield
    finally:
        torch.use_deterministic_algorithms(enabled, warn_only=warn_only)
        inductor_config.deterministic = inductor
        torch.utils.deterministic.fill_uninitialized_memory = fill


@contextmanager
def keep_implementation(optimizer: torch.optim.Optimizer) -> Iterator[None]:
    """Keep ``optimizer``'s implementation switches (``fused``, ``foreach``) across a
    ``load_state_dict`` inside the block, which takes them from the saved groups: a checkpoint
    written by a plain-loop Adam would turn a fused one back into the loop."""
    switches = [{key: group[key] for key in ("fused", "foreach") if key in group} for group in optimizer.param_groups]
    try:
        yield
    finally:
        for group, kept in zip(optimizer.param_groups, switches):
            group.update(kept)
            fused, capturable = group.get("fused"), group.get("capturable")
            for param in group["params"]:
                step = optimizer.state.get(param, {}).get("step")
                if not torch.is_tensor(step):
                    continue
                if fused:  # the fused kernels want the step count as float32 on the parameter's device
                    optimizer.state[param]["step"] = step.to(device=param.device, dtype=torch.float32)
                elif not capturable:  # the loop keeps it on the CPU (on a GPU: no sync per step)
                    optimizer.state[param]["step"] = step.to(device="cpu", dtype=_scalar_dtype())


def _scalar_dtype() -> torch.dtype:
    """The dtype torch's optimisers give their step counts (``torch.optim.optimizer._get_scalar_dtype``)."""
    return torch.float64 if torch.get_default_dtype() == torch.float64 else torch.float32
