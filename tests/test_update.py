"""GradientStep: the compiled PPO step gives the eager step's losses and parameters."""

import copy
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector

from gnnpolicy.training import GradientStep, import_recipe, parse_overrides
from gnnpolicy.training.gradient_step import deterministic_algorithms
LOSS_KEYS = ["loss_objective", "loss_critic"]


def recipe():
    return import_recipe(Path(__file__).resolve().parents[1] / "recipes" / "ppo_centipede.py")


def a_run_and_a_batch():
    """The PPO recipe's parts on 2 robots (eager) and one collected batch of 128 frames."""
    r = recipe()
    cfg = r.config(["env.num_envs=2", "collector.frames_per_batch=128", "optim.minibatch_size=64", "optim.compile=false"])
    run = r.build(cfg, torch.device("cpu"))
    collector = Collector(run.env, run.actor, frames_per_batch=128, total_frames=128,
                          auto_register_policy_transforms=False)
    data = next(iter(collector))
    collector.shutdown()
    run.eval_env.close()
    return run, data


def test_gradient_step_sums_the_loss_terms_and_clips():
    class Loss(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.full((2,), 10.0))

        def forward(self, td):
            return TensorDict({"loss_a": (self.w * td["x"]).sum(), "loss_b": self.w.sum(), "kl": self.w.mean()})

    loss = Loss()
    step = GradientStep(loss, torch.optim.SGD(loss.parameters(), lr=1.0), ["loss_a", "loss_b"],
                        ["kl"], optional_keys=["loss_missing"], max_grad_norm=1.0)
    out = step(TensorDict({"x": torch.ones(2)}))
    assert set(out) == {"loss_a", "loss_b", "kl", "grad_norm"}
    assert out["grad_norm"].item() == pytest.approx(8**0.5)  # gradient (2, 2) before the clip
    assert loss.w.detach().tolist() == pytest.approx([10 - 0.5**0.5] * 2)  # clipped to norm 1
    misspelt = GradientStep(loss, torch.optim.SGD(loss.parameters(), lr=1.0), ["loss_a", "loss_bb"])
    with pytest.raises(KeyError, match=r"the loss wrote no \['loss_bb'\]; it wrote \['kl', 'loss_a', 'loss_b'\]"):
        misspelt(TensorDict({"x": torch.ones(2)}))


@pytest.mark.parametrize("compile", [False, True])
def test_a_step_of_some_parameters_leaves_the_others_without_grads_or_optimiser_state(compile):
    class Two(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.trained, self.held = torch.nn.Linear(2, 1), torch.nn.Linear(2, 1)

        def forward(self, td):
            # the held layer is in the graph (as the actor is in ClipPPOLoss's), its term not summed
            return TensorDict({"loss_a": self.trained(td["x"]).pow(2).mean(), "loss_b": self.held(td["x"]).mean()})

    loss = Two()
    optimizer = torch.optim.Adam(loss.parameters(), lr=0.1)
    held = [p.detach().clone() for p in loss.held.parameters()]
    step = GradientStep(loss, optimizer, ["loss_a"], ["loss_b"], compile=compile,
                        params=list(loss.trained.parameters()))
    for _ in range(3):
        step(TensorDict({"x": torch.ones(4, 2)}))
    for p, before in zip(loss.held.parameters(), held):
        assert p.grad is None and p not in optimizer.state and torch.equal(p, before)
    assert all(p in optimizer.state for p in loss.trained.parameters())
    with pytest.raises(ValueError, match="must be one of the optimizer's"):
        GradientStep(loss, optimizer, ["loss_a"], params=[torch.nn.Parameter(torch.ones(1))])


def test_compiled_ppo_step_matches_the_eager_step():
    run, data = a_run_and_a_batch()
    with torch.no_grad():
        run.advantage(data)
    batches = data.reshape(-1).split(64)
    start = copy.deepcopy(run.loss_module.state_dict())
    initial = {name: p.detach().clone() for name, p in run.loss_module.named_parameters()}

    def two_steps(compile):
        run.loss_module.load_state_dict(start)
        optimizer = torch.optim.Adam(run.loss_module.parameters(), lr=1e-3, eps=1e-5)
        step = GradientStep(run.loss_module, optimizer, LOSS_KEYS, ["kl_approx", "clip_fraction"],
                            optional_keys=["loss_entropy"], max_grad_norm=0.5, compile=compile)
        outs = [step(batch.clone()) for batch in batches]
        return outs, {name: p.detach().clone() for name, p in run.loss_module.named_parameters()}

    from torch._dynamo.utils import counters

    eager_outs, eager_params = two_steps(False)
    counters.clear()
    compiled_outs, compiled_params = two_steps(True)
    assert dict(counters["graph_break"]) == {}  # the whole PPO loss is one graph
    # Fused kernels sum in another order: float32 rounding, relative 1e-4.
    for eager, compiled in zip(eager_outs, compiled_outs):
        assert set(eager) == set(compiled)
        for key in eager:
            torch.testing.assert_close(compiled[key], eager[key], rtol=1e-4, atol=1e-5)
    assert eager_params.keys() == compiled_params.keys()
    for name in eager_params:
        torch.testing.assert_close(compiled_params[name], eager_params[name], rtol=1e-4, atol=1e-5)
    moved = [name for name in eager_params if not torch.equal(eager_params[name], initial[name])]
    assert len(moved) == len(initial)  # every parameter moved


def test_the_recipes_loss_gives_torchrls_functional_loss_its_losses_and_gradients():
    """The recipe's ClipPPOLoss calls its networks as they are (``functional=False``, a shorter
    compile); TorchRL's default swaps their parameters in on each call. The two agree exactly."""
    from torchrl.objectives import ClipPPOLoss

    run, data = a_run_and_a_batch()
    assert not run.loss_module.functional
    with torch.no_grad():
        run.advantage(data)
    batch = data.reshape(-1)[:64]
    loss = parse_overrides(recipe().Config, []).loss
    functional = ClipPPOLoss(run.actor, run.critic, clip_epsilon=loss.clip_epsilon, entropy_bonus=loss.entropy_coeff > 0,
                             entropy_coeff=loss.entropy_coeff, critic_coeff=loss.critic_coeff, loss_critic_type="l2",
                             normalize_advantage=True)
    assert functional.functional
    their_params, our_params = list(functional.parameters()), list(run.loss_module.parameters())
    assert len(their_params) == len(our_params) and all(a is b for a, b in zip(their_params, our_params))

    def losses_and_grads(loss_module):
        loss_module.zero_grad(set_to_none=True)
        out = loss_module(batch.clone())
        terms = [key for key in out.keys() if key.startswith("loss_")]
        torch.stack([out[key] for key in terms]).sum().backward()
        return {key: out[key].detach() for key in terms}, [p.grad.clone() for p in loss_module.parameters()]

    ours, ours_grads = losses_and_grads(run.loss_module)
    theirs, theirs_grads = losses_and_grads(functional)
    assert ours.keys() == theirs.keys() and {"loss_objective", "loss_critic"} <= ours.keys()
    for key in ours:
        assert torch.equal(ours[key], theirs[key]), key
    assert all(torch.equal(a, b) for a, b in zip(ours_grads, theirs_grads))


def test_a_fused_adam_stays_fused_when_it_loads_a_plain_adams_state():
    from gnnpolicy.training.gradient_step import keep_implementation

    plain_net, fused_net = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    plain = torch.optim.Adam(plain_net.parameters(), lr=0.1)
    plain_net(torch.ones(3)).sum().backward()
    default = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)  # a plain Adam's step count is then float64: the fused one wants float32
    try:
        plain.step()
    finally:
        torch.set_default_dtype(default)
    assert plain.state[plain_net.weight]["step"].dtype == torch.float64
    fused_net.load_state_dict(plain_net.state_dict())  # a checkpoint of both after one step
    fused = torch.optim.Adam(fused_net.parameters(), lr=0.1, fused=True)
    without = torch.optim.Adam(torch.nn.Linear(3, 2).parameters(), lr=0.1, fused=True)
    saved = copy.deepcopy(plain.state_dict())  # as from a checkpoint file: tensors of its own
    without.load_state_dict(copy.deepcopy(saved))
    assert not without.param_groups[0]["fused"], "torch takes the switches from the saved groups"
    with keep_implementation(fused):
        fused.load_state_dict(saved)
    assert fused.param_groups[0]["fused"] is True
    assert all(fused.state[p]["step"].dtype == torch.float32 for p in fused_net.parameters())
    for net, optimizer in ((plain_net, plain), (fused_net, fused)):  # the next step is the same step
        optimizer.zero_grad()
        net(torch.ones(3)).sum().backward()
        optimizer.step()
    for mine, reference in zip(fused_net.parameters(), plain_net.parameters()):
        torch.testing.assert_close(mine, reference)


def test_the_compiled_step_is_one_graph_without_a_break():
    # A graph break (``backward`` inside the compiled function was one) makes Dynamo trace the
    # whole loss twice: about 7 s more of the PPO recipe's first step.
    from torch._dynamo.utils import counters

    loss = torch.nn.Linear(2, 1)
    step = GradientStep(lambda td: TensorDict({"loss": loss(td["x"]).pow(2).mean()}),
                        torch.optim.SGD(loss.parameters(), lr=0.1), ["loss"], compile=True)
    torch._dynamo.reset()
    counters.clear()
    step(TensorDict({"x": torch.ones(4, 2)}))
    assert dict(counters["graph_break"]) == {}
    assert counters["stats"]["unique_graphs"] == 1
    # one term, kept apart from its detached copy: the gradient of (w x + b)^2 at x = 1
    expected = 2 * (loss.weight.detach().sum() + loss.bias.detach())
    assert loss.weight.grad is not None
    step.optimizer.zero_grad()
    objective, _ = step._objective(TensorDict({"x": torch.ones(4, 2)}))
    objective.backward()
    torch.testing.assert_close(loss.bias.grad, expected)


def test_a_loss_term_that_is_not_one_value_is_refused():
    w = torch.nn.Parameter(torch.ones(3))
    step = GradientStep(lambda td: TensorDict({"loss": w * td["x"]}), torch.optim.SGD([w], lr=0.1), ["loss"])
    with pytest.raises(ValueError, match=r"each loss term must be a single value; \{'loss': \(3,\)\}"):
        step(TensorDict({"x": torch.ones(3)}))


def test_the_ppo_minibatches_hold_what_the_loss_reads():
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.objectives import ClipPPOLoss, KLPENPPOLoss

    from gnnpolicy.training.ppo import minibatch_entries, ppo_minibatch_keys

    run, data = a_run_and_a_batch()
    keys = ppo_minibatch_keys(run.loss_module)
    assert {"action", "action_log_prob", "advantage", "value_target"} <= set(keys)
    assert not [key for key in keys if isinstance(key, tuple) and key[0] == "next"]
    with torch.no_grad():
        run.advantage(data)  # as the recipes do once per batch
    buffer = ReplayBuffer(storage=LazyTensorStorage(128))
    buffer.extend(minibatch_entries(data, run.loss_module).reshape(-1))
    stored = buffer.storage[:]
    assert set(stored.keys(include_nested=True, leaves_only=True)) == set(keys)
    full = data.reshape(-1)
    torch.manual_seed(0)
    on_full = run.loss_module(full.clone())
    torch.manual_seed(0)
    on_kept = run.loss_module(stored.clone())
    for key in ("loss_objective", "loss_critic", "kl_approx"):
        torch.testing.assert_close(on_kept[key], on_full[key], rtol=0, atol=0)
    # a mask entry the batch has is kept (PPO's advantage standardisation reads shifted_valid)
    masked = data.clone()
    masked["shifted_valid"] = torch.ones(masked.shape, dtype=torch.bool)
    assert set(minibatch_entries(masked, run.loss_module).keys(True, True)) == {*keys, "shifted_valid"}
    with pytest.raises(KeyError, match="the PPO minibatches need action_log_prob, which the batch does not have"):
        minibatch_entries(data.exclude("action_log_prob"), run.loss_module)
    # KLPENPPOLoss also reads the old distribution's parameters; clip_value the old value
    kl_keys = ppo_minibatch_keys(KLPENPPOLoss(run.actor, run.critic))
    assert {"loc", "scale"} <= set(kl_keys) and "state_value" not in kl_keys
    assert "state_value" in ppo_minibatch_keys(ClipPPOLoss(run.actor, run.critic, clip_value=0.2))
    assert ppo_minibatch_keys(torch.nn.Linear(1, 1)) is None  # not a PPO loss: the whole batch


@pytest.mark.skipif(torch.get_num_threads() < 2, reason="the atomic adds race only on two or more threads")
def test_the_compiled_step_repeats_exactly_through_a_scatter():
    """An embedding's backward sums many rows into a few: compiled without torch's deterministic
    algorithms, Inductor writes it as atomic adds on parallel threads, and the sums came out in
    another order from call to call (two runs of one seed parted within their first iterations)."""
    torch.manual_seed(0)
    table = torch.nn.Embedding(4, 256)
    index = torch.randint(0, 4, (8192,))

    def loss(batch):
        return {"loss": (table(batch["index"]) * batch["x"]).tanh().sum()}

    batch = TensorDict({"index": index, "x": torch.randn(8192, 256)})
    start = copy.deepcopy(table.state_dict())
    step = GradientStep(loss, torch.optim.SGD(table.parameters(), lr=1.0), ["loss"], compile=True)
    weights = []
    for _ in range(6):
        table.load_state_dict(start)
        step(batch)
        weights.append(table.weight.detach().clone())
    assert all(torch.equal(w, weights[0]) for w in weights[1:])


def test_deterministic_algorithms_restore_what_was_set():
    import torch._inductor.config as inductor_config

    torch.use_deterministic_algorithms(True)  # strict, and Inductor's mode on with it
    try:
        with deterministic_algorithms():
            assert torch.are_deterministic_algorithms_enabled()
            assert not torch.is_deterministic_algorithms_warn_only_enabled()  # strict stays strict
        assert inductor_config.deterministic and not torch.is_deterministic_algorithms_warn_only_enabled()
    finally:
        torch.use_deterministic_algorithms(False)
    with deterministic_algorithms():
        assert torch.is_deterministic_algorithms_warn_only_enabled() and not inductor_config.deterministic
        assert not torch.utils.deterministic.fill_uninitialized_memory
    assert not torch.are_deterministic_algorithms_enabled() and not inductor_config.deterministic
    assert torch.utils.deterministic.fill_uninitialized_memory
