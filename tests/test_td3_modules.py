"""make_td3_actor_critic: deterministic actors inside the bounds, Q networks for any size, a real TD3Loss update."""

import pytest
import torch
from torchrl.objectives import TD3Loss
from torchrl.objectives.utils import ValueEstimators

import gnnpolicy
from gnnpolicy.modules import BoundedOutput, make_td3_actor_critic, td3_noise
from gnnpolicy.losses.td3_loss import FirstCriticTD3Loss


def env_of(env_id, num_envs=4):
    return gnnpolicy.make_env(env_id, num_envs=num_envs, seed=0, num_threads=1)


@pytest.mark.parametrize("model", ["ggnn", "mlp"])
@pytest.mark.parametrize("env_id", ["gnnpolicy/Centipede-6-v0", "Humanoid-v5"])
def test_the_actor_stays_inside_the_bounds_for_any_input(model, env_id):
    env = env_of(env_id)
    actor, _ = make_td3_actor_critic(model, env, num_steps=2, critic_steps=2)
    td = env.reset()
    td["node_obs"] = torch.randn_like(td["node_obs"]) * 1e3  # far outside anything normalised
    action = actor(td)["action"]
    low, high = env.action_spec_unbatched.space.low, env.action_spec_unbatched.space.high
    assert action.shape == env.action_spec.shape
    assert bool(((action >= low) & (action <= high)).all())
    saturated = actor.module.head(torch.full(action.shape, 50.0))  # the largest raw output gives the bound
    torch.testing.assert_close(saturated, high.expand_as(saturated))
    if env_id == "Humanoid-v5":
        assert float(high.max()) == pytest.approx(0.4)  # the env's bound, never a constant 1
    env.close()


def test_bounded_output_maps_onto_asymmetric_bounds_and_linear_is_unbounded():
    low, high = torch.tensor([-1.0, 0.0, 2.0]), torch.tensor([3.0, 0.5, 2.5])
    tanh = BoundedOutput(low, high)
    out = tanh(torch.tensor([[-50.0, 0.0, 50.0]]))
    torch.testing.assert_close(out, torch.tensor([[-1.0, 0.25, 2.5]]))
    torch.testing.assert_close(tanh.relative(out), torch.tensor([[-1.0, 0.0, 1.0]]))
    linear = BoundedOutput(low, high, "linear")
    assert torch.equal(linear(torch.tensor([7.0, -7.0, 0.0])), torch.tensor([7.0, -7.0, 0.0]))
    with pytest.raises(ValueError, match="unknown output stage 'relu'; allowed: \\('tanh', 'linear'\\)"):
        BoundedOutput(low, high, "relu")


def test_the_ggnn_q_network_gives_one_value_per_sample_on_any_size_with_the_same_weights():
    env6, env8 = env_of("gnnpolicy/Centipede-6-v0", 3), env_of("gnnpolicy/Centipede-8-v0", 3)
    actor6, q6 = make_td3_actor_critic("ggnn", env6, num_steps=2, critic_steps=2)
    actor8, q8 = make_td3_actor_critic("ggnn", env8, num_steps=2, critic_steps=2)
    actor8.load_state_dict(actor6.state_dict())
    q8.load_state_dict(q6.state_dict())
    for env, actor, q in ((env6, actor6, q6), (env8, actor8, q8)):
        td = q(actor(env.reset()))
        assert td["state_action_value"].shape == (3, 1)
        assert torch.isfinite(td["state_action_value"]).all()
    with pytest.raises(ValueError, match="Centipede-6"):  # a network on the wrong robot fails where they meet
        q6(actor8(env8.reset()))
    env6.close()
    env8.close()


@pytest.mark.parametrize("model", ["ggnn", "mlp"])
def test_a_td3_update_through_the_real_loss_moves_the_actor_and_both_critics(model):
    env = env_of("gnnpolicy/Centipede-6-v0")
    actor, qvalue = make_td3_actor_critic(model, env, num_steps=2, critic_steps=2)
    batch = env.rollout(8, actor, break_when_any_done=False).reshape(-1)
    loss = TD3Loss(actor, qvalue, action_spec=env.action_spec_unbatched)  # the critics run under vmap
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
    before = {name: p.detach().clone() for name, p in loss.named_parameters()}
    out = loss(batch)
    assert torch.isfinite(out["loss_actor"]) and torch.isfinite(out["loss_qvalue"])
    (out["loss_actor"] + out["loss_qvalue"]).backward()
    torch.optim.Adam(loss.parameters(), lr=1e-3).step()
    params = dict(loss.named_parameters())
    actor_moved = any(not torch.equal(params[n], before[n]) for n in params if n.startswith("actor_network"))
    critic_names = [n for n in params if n.startswith("qvalue_network")]
    assert actor_moved and critic_names
    for member in range(2):  # TD3's two critics are one stacked parameter set
        assert any(not torch.equal(params[n][member], before[n][member]) for n in critic_names)
    env.close()


def test_the_ablation_switches_build_and_bad_ones_are_refused():
    env = env_of("gnnpolicy/Centipede-6-v0", 2)
    actor, qvalue = make_td3_actor_critic("ggnn", env, num_steps=1, critic_steps=1, output_stage="linear",
                                          activation="relu")
    assert isinstance(actor.module.ggnn.input_activation, torch.nn.ReLU)
    assert qvalue(actor(env.reset()))["state_action_value"].shape == (2, 1)
    with pytest.raises(ValueError, match="unknown activation 'gelu'; allowed: \\('tanh', 'relu'\\)"):
        make_td3_actor_critic("ggnn", env, activation="gelu")
    with pytest.raises(ValueError, match="unknown model 'gcn'"):
        make_td3_actor_critic("gcn", env)
    env.close()


def test_target_policy_noise_is_relative_to_the_bounds():
    humanoid = env_of("Humanoid-v5", 1)
    noise = td3_noise(humanoid.action_spec_unbatched)
    assert noise["policy_noise"] == pytest.approx(0.2 * 0.4) and noise["noise_clip"] == pytest.approx(0.5 * 0.4)
    centipede = env_of("gnnpolicy/Centipede-6-v0", 1)
    assert td3_noise(centipede.action_spec_unbatched) == pytest.approx({"policy_noise": 0.2, "noise_clip": 0.5})
    from torchrl.data import Bounded
    with pytest.raises(ValueError, match="the motors' ranges differ"):
        td3_noise(Bounded(torch.tensor([-1.0, 0.0]), torch.tensor([1.0, 0.5]), shape=(2,)))
    humanoid.close()
    centipede.close()


@pytest.mark.parametrize("model", ["ggnn", "mlp"])
def test_the_first_critic_actor_loss_is_torchrls_with_the_same_gradients(model):
    env = env_of("gnnpolicy/Centipede-6-v0")
    actor, qvalue = make_td3_actor_critic(model, env, num_steps=2, critic_steps=2)
    batch = env.rollout(8, actor, break_when_any_done=False).reshape(-1)
    ours = FirstCriticTD3Loss(actor, qvalue, action_spec=env.action_spec_unbatched)
    theirs = TD3Loss(actor, qvalue, action_spec=env.action_spec_unbatched)
    theirs.load_state_dict(ours.state_dict())
    with torch.no_grad():  # the two critics differ, so a loss through the second would show
        for p in ours.qvalue_network_params.values(True, True):
            if p.requires_grad:
                p[1].add_(0.1 * torch.randn_like(p[1]))
        theirs.load_state_dict(ours.state_dict())
    results = []
    for loss in (ours, theirs):
        value, metadata = loss.actor_loss(batch)
        value.backward()
        actor_params = [p for p in loss.actor_network_params.values(True, True) if p.requires_grad]
        critic_params = [p for p in loss.qvalue_network_params.values(True, True) if p.requires_grad]
        results.append((value.detach(), [p.grad.clone() for p in actor_params], metadata["state_action_value_actor"]))
        assert all(p.grad is None for p in critic_params), "the actor loss trains no critic"
        loss.zero_grad(set_to_none=True)
    (ours_value, ours_grads, ours_q), (their_value, their_grads, their_q) = results
    torch.testing.assert_close(ours_value, their_value)
    for mine, reference in zip(ours_grads, their_grads, strict=True):
        torch.testing.assert_close(mine, reference)
    assert ours_q.shape == (1, 32)
    torch.testing.assert_close(ours_q[0], their_q[0])  # vmapped or not: float32 rounding
    assert not torch.allclose(their_q[0], their_q[1]), "the second critic must differ for the test to tell"

    # With prioritised replay's importance weights, as TorchRL weighs its actor loss
    batch[ours.tensor_keys.priority_weight] = torch.rand(batch.shape[0])
    torch.testing.assert_close(ours.actor_loss(batch)[0], theirs.actor_loss(batch)[0])
    env.close()
