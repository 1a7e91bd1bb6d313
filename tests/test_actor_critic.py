"""Actors and critics: the same weights on Centipede-4/6/8, a PPO step through the real loss."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

import gnnpolicy
from gnnpolicy.modules import make_actor_critic


def env(n=6, num_envs=3, **kwargs):
    return gnnpolicy.make_env(f"gnnpolicy/Centipede-{n}-v0", num_envs=num_envs, seed=0, **kwargs)


@pytest.mark.parametrize("model", ["ggnn", "mlp"])
def test_actor_and_critic_outputs(model):
    e = env()
    actor, critic = make_actor_critic(model, e)
    td = critic(actor(e.reset()))
    assert td["action"].shape == (3, 16) and td["action"].dtype == torch.float32
    assert td["action_log_prob"].shape == (3,)
    assert td["state_value"].shape == (3, 1)
    assert td["scale"].shape == (3, 16) and torch.allclose(td["scale"], torch.ones(3, 16))
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = actor(e.reset())
        torch.testing.assert_close(td["action"], td["loc"])


def test_same_actor_weights_on_centipede_4_6_8():
    actors = {n: make_actor_critic("ggnn", env(n))[0] for n in (4, 6, 8)}
    for n in (4, 8):
        actors[n].load_state_dict(actors[6].state_dict())
    for n, actor in actors.items():
        e = env(n)
        td = actor(e.reset())
        assert td["action"].shape == (3, e.graph.num_actions)
    # Each motor's action is its own joint's node output: with outputs far from 0 (the output
    # layer scaled up from its small initial gain), a change to one node's output moves that
    # node's motor alone, and every motor reads the node of the joint it drives.
    e8 = env(8, num_envs=1, normalize=None)
    actor = actors[8].module[0].module  # GGNNPolicyNet
    with torch.no_grad():
        for p in actor.ggnn.output.parameters():
            p.mul_(300.0)
    model = e8.model
    joints = [model.joint(model.actuator(a).trnid[0]).name for a in range(model.nu)]
    assert [e8.graph.node_names[i] for i in e8.graph.actuator_nodes.tolist()] == joints
    obs = e8.reset()["node_obs"]
    with torch.no_grad():
        per_node = actor.ggnn(obs)
        loc = actor(obs)[0]
    assert per_node.abs().min() > 0.05 and per_node.std() > 0.05, "outputs that tell the nodes apart"
    node, motor = e8.graph.node_names.index("ankle_7"), joints.index("ankle_7")
    moved = per_node.clone()
    moved[0, node] += 0.5
    ggnn_forward = actor.ggnn.forward
    actor.ggnn.forward = lambda x: moved  # the network's output with one node's changed
    try:
        with torch.no_grad():
            loc_moved = actor(obs)[0]
    finally:
        actor.ggnn.forward = ggnn_forward
    assert ((loc_moved - loc).abs() > 1e-4).nonzero()[:, -1].tolist() == [motor], "its own motor alone"


def test_log_std_is_shared_by_node_type():
    e = env()
    actor, _ = make_actor_critic("ggnn", e)
    net = actor.module[0].module
    with torch.no_grad():
        net.log_std[e.graph.type_vocabulary.index("ankle")] = 1.0
    scale = actor(e.reset())["scale"][0]
    names = [e.model.actuator(a).name for a in range(e.model.nu)]
    for i, name in enumerate(names):
        assert scale[i].item() == pytest.approx(torch.e if name.startswith("ankle") else 1.0)


@pytest.mark.parametrize("model,critic_kind", [("ggnn", "ggnn"), ("ggnn", "mlp"), ("mlp", "mlp"), ("mlp", "ggnn")])
def test_ppo_iteration_is_finite_and_changes_weights(model, critic_kind):
    e = env(num_envs=4)
    actor, critic = make_actor_critic(model, e, critic=critic_kind)
    with torch.no_grad():
        data = e.rollout(16, actor, break_when_any_done=False)
        GAE(gamma=0.99, lmbda=0.95, value_network=critic)(data)
    loss = ClipPPOLoss(actor, critic, normalize_advantage=True)
    before = [p.detach().clone() for p in loss.parameters()]
    optim = torch.optim.Adam(loss.parameters(), lr=1e-3)
    out = loss(data.reshape(-1))
    total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    assert torch.isfinite(total)
    total.backward()
    optim.step()
    changed = [not torch.equal(b, p) for b, p in zip(before, loss.parameters())]
    assert all(changed), "every parameter gets a gradient step"


def test_unknown_model():
    with pytest.raises(ValueError, match="unknown model 'gcn'; allowed"):
        make_actor_critic("gcn", env())
    with pytest.raises(ValueError, match="unknown critic 'gcn'; allowed"):
        make_actor_critic("ggnn", env(), critic="gcn")


def test_critic_kind_defaults_to_the_actor_kind():
    from gnnpolicy.modules import GGNNValueNet, MLPValueNet

    e = env()
    for model, expected in (("ggnn", GGNNValueNet), ("mlp", MLPValueNet)):
        critic = make_actor_critic(model, e)[1]
        assert isinstance(critic.module, expected)
    mlp_critic = make_actor_critic("ggnn", e, critic="mlp")[1]
    assert isinstance(mlp_critic.module, MLPValueNet)
    assert mlp_critic(e.reset())["state_value"].shape == (3, 1)
    ggnn_critic = make_actor_critic("ggnn", e, critic="ggnn", critic_kwargs={"num_steps": 2})[1]
    assert ggnn_critic.module.ggnn.propagation.num_steps == 2


def test_actor_explores_in_rollouts_and_not_in_deterministic_mode():
    e = env()
    actor, _ = make_actor_critic("ggnn", e)
    with torch.no_grad():
        data = e.rollout(3, actor)
        assert not torch.allclose(data["action"], data["loc"])
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            data = e.rollout(3, actor)
    torch.testing.assert_close(data["action"], data["loc"])
