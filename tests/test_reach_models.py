"""CNN-GN and its baselines: every model and ablation builds, acts inside the bounds and trains a
PPO step on both tasks; PPO never reaches the encoder; the image features transform; run parts."""

import pytest
import torch
from torchrl.envs import ExplorationType, set_exploration_type
from torchrl.envs.utils import check_env_specs
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

import gnnpolicy
from gnnpolicy.modules import REACH_MODELS, make_reach_actor_critic, reach_encoder, without_encoder
from gnnpolicy.modules.cnn_gn import PixelFeatures, joint_adjacency
from gnnpolicy.nn import TargetHead
from gnnpolicy.training.reach_encoder import EncoderStep
from gnnpolicy.training import agent_spec, load_run
from gnnpolicy.training.reach_encoder import EncoderTraining, HeldLinearDecay, reach_evaluation
from gnnpolicy.transforms import ImageFeatures, pixels_to_image
from gnnpolicy.training import save_checkpoint

TASKS = {"planar": "gnnpolicy/PlanarReach-v0", "arm": "gnnpolicy/ArmReach-v0"}
VARIANTS = [(model, {}) for model in REACH_MODELS] + [
    ("cnn-gn", {"input_models": False}), ("cnn-gn", {"output": "shared"}), ("cnn-gn", {"output": "per_node"})]


def reach_env(task, pixels=True, num_envs=2, seed=0):
    return gnnpolicy.make_env(TASKS[task], num_envs=num_envs, normalize=None, seed=seed, image_size=32, pixels=pixels,
                              num_threads=1)


def ppo_step(env, actor, critic):
    """One PPO gradient step on a short rollout, as the recipe does it: the env computes the
    image features, the loss uses the networks without the encoder. Returns the loss module."""
    encoder = reach_encoder(actor)
    if encoder is not None:
        env.append_transform(ImageFeatures(encoder))
    policy, value = without_encoder(actor), without_encoder(critic)
    with torch.no_grad():
        batch = env.rollout(6, policy, break_when_any_done=False)
        GAE(gamma=0.99, lmbda=0.95, value_network=value)(batch)
    loss = ClipPPOLoss(policy, value, entropy_bonus=False)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-2)
    out = loss(batch.reshape(-1))
    (out["loss_objective"] + out["loss_critic"]).backward()
    optimizer.step()
    return loss, out


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("model,kwargs", VARIANTS, ids=[f"{m}{''.join(f'-{k}={v}' for k, v in kw.items())}" for m, kw in VARIANTS])
def test_every_model_and_ablation_acts_inside_the_bounds_and_trains(request, task, model, kwargs):
    if model.startswith("cnn"):  # the image models render; gn and mlp run without a GL context
        request.getfixturevalue("gl")
    env = reach_env(task, pixels=model.startswith("cnn"))
    actor, critic = make_reach_actor_critic(model, env, **kwargs)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = critic(actor(env.reset()))
    assert td["action"].shape == env.action_spec.shape and td["state_value"].shape == (2, 1)
    assert env.action_spec.is_in(td["action"])
    # Driven far out (the output layer's weights x 1e6, the mean near a bound), it stays inside them.
    policy = without_encoder(actor).module[0].module
    with torch.no_grad():
        for p in (policy.node_weight,) if kwargs.get("output") == "per_node" else (policy.out if hasattr(policy, "out") else policy.mlp[-1]).parameters():
            p.mul_(1e6)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            loc = actor(env.reset())["action"]
    low, high = env.action_spec.space.low, env.action_spec.space.high
    assert ((loc >= low) & (loc <= high)).all() and ((2 * loc - low - high).abs() / (high - low)).max() > 0.95
    with torch.no_grad():
        for p in (policy.node_weight,) if kwargs.get("output") == "per_node" else (policy.out if hasattr(policy, "out") else policy.mlp[-1]).parameters():
            p.div_(1e6)
        # Samples leave the bounds (one std of 1 against bounds of +-1 or less); each robot
        # gets the clipped command, and the tensordict keeps the sample for its log-prob.
        for _ in range(20):
            sampled = actor(env.reset())
            if not env.action_spec.is_in(sampled["action"]):
                break
        assert not env.action_spec.is_in(sampled["action"])
        env.step(sampled)
    n = env.action_spec.shape[-1]
    ctrl = torch.tensor([copy.data.ctrl[:n] for copy in env.base_env.envs], dtype=torch.float32)
    torch.testing.assert_close(ctrl, sampled["action"].clamp(low, high))
    before = [p.detach().clone() for p in without_encoder(actor).parameters()]
    _, out = ppo_step(env, actor, critic)
    assert torch.isfinite(out["loss_objective"]) and torch.isfinite(out["loss_critic"])
    assert any(not torch.equal(a, b) for a, b in zip(before, without_encoder(actor).parameters()))
    env.close()


def test_no_ppo_gradient_reaches_the_encoder_and_its_own_step_trains_it(gl):
    env = reach_env("planar")
    actor, critic = make_reach_actor_critic("cnn-gn", env)
    encoder = reach_encoder(actor)
    assert encoder is reach_encoder(critic)  # one encoder, shared
    before = [p.detach().clone() for p in encoder.parameters()]
    loss, _ = ppo_step(env, actor, critic)
    assert all(p.grad is None for p in encoder.parameters())
    assert not {id(p) for p in encoder.parameters()} & {id(p) for p in loss.parameters()}
    assert all(torch.equal(a, b) for a, b in zip(before, encoder.parameters()))
    # The whole actor (which computes the features itself) passes no gradient to it either.
    with torch.no_grad():
        batch = env.rollout(3, without_encoder(actor), break_when_any_done=False)
    actor(batch.exclude("image_feature"))["loc"].sum().backward()
    assert all(p.grad is None for p in encoder.parameters())
    # The auxiliary step is the one that trains it.
    step = EncoderStep(encoder, TargetHead(encoder.features))
    step(pixels_to_image(batch["pixels"].flatten(0, 1)), batch["target"].flatten(0, 1))
    assert any(not torch.equal(a, b) for a, b in zip(before, encoder.parameters()))
    env.close()


def test_the_image_features_transform_writes_the_encoders_features_once_per_frame(gl):
    env = reach_env("arm")
    actor, _ = make_reach_actor_critic("cnn-mlp-img", env)
    env.append_transform(ImageFeatures(reach_encoder(actor)))
    check_env_specs(env)
    batch = env.rollout(3, without_encoder(actor), break_when_any_done=False)
    assert batch["image_feature"].shape == (2, 3, 128) and batch["next", "image_feature"].shape == (2, 3, 128)
    expected = PixelFeatures(reach_encoder(actor))(batch["next", "pixels"])
    torch.testing.assert_close(batch["next", "image_feature"], expected)
    # The whole actor on a plain env (it encodes the images itself) acts as the head on the transformed one.
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        whole = actor(batch[:, 0].exclude("image_feature", "loc", "scale", "action", "action_log_prob"))
        head = without_encoder(actor)(batch[:, 0].clone())
    torch.testing.assert_close(whole["loc"], head["loc"])
    env.close()
    with pytest.raises(KeyError, match="reads 'pixels', which this env does not write"):
        plain = reach_env("arm", pixels=False)
        plain.append_transform(ImageFeatures(reach_encoder(actor)))
        plain.observation_spec  # specs are transformed when first read


def test_clear_errors_for_a_model_the_env_or_the_ablation_cannot_serve():
    env = reach_env("planar", pixels=False)
    with pytest.raises(ValueError, match="model='cnn-gn' reads camera images, and this env has none"):
        make_reach_actor_critic("cnn-gn", env)
    with pytest.raises(ValueError, match="not a reaching model; allowed: cnn-gn, cnn-mlp, cnn-mlp-img, gn, mlp"):
        make_reach_actor_critic("ggnn", env)
    with pytest.raises(ValueError, match="output='shared' is an ablation of the graph models"):
        make_reach_actor_critic("mlp", env, output="shared")
    with pytest.raises(ValueError, match="output='sum'; allowed: pooled, shared, per_node"):
        make_reach_actor_critic("gn", env, output="sum")
    centipede = gnnpolicy.make_env("gnnpolicy/Centipede-4-v0", normalize=None)
    with pytest.raises(ValueError, match="takes a reaching task's env"):
        make_reach_actor_critic("gn", centipede)


def test_the_gcn_runs_over_the_joints_with_self_loops_and_the_papers_end_effector_edges():
    planar, arm = reach_env("planar", pixels=False), reach_env("arm", pixels=False)
    torch.testing.assert_close(joint_adjacency(planar.graph), torch.full((2, 2), 0.5))
    chain = (torch.arange(6)[:, None] - torch.arange(6)).abs() <= 1
    a = joint_adjacency(arm.graph, end_effector_edges=False)
    assert a.shape == (6, 6) and torch.equal(a > 0, chain)
    torch.testing.assert_close(a, a.T)
    paper = joint_adjacency(arm.graph)  # the default: every joint also gathers from the last one
    expected = chain.clone()
    expected[:, 5] = True
    assert torch.equal(paper > 0, expected)
    actor, _ = make_reach_actor_critic("gn", arm)
    torch.testing.assert_close(actor.module[0].module.adjacency, paper)
    chain_actor, _ = make_reach_actor_critic("gn", arm, end_effector_edges=False)
    torch.testing.assert_close(chain_actor.module[0].module.adjacency, a)


def test_initialisation_follows_the_paper():
    env = reach_env("planar", pixels=False)
    actor, critic = make_reach_actor_critic("gn", env)
    policy, value = actor.module[0].module, critic.module
    out_weight, value_weight = policy.out.weight, value.mlp[-1].weight
    # Orthogonal rows scaled by the gain: the 2 x 256 output has row norms 0.01, the value output 1.
    torch.testing.assert_close(out_weight.norm(dim=1), torch.full((2,), 0.01))
    torch.testing.assert_close(value_weight.norm(dim=1), torch.ones(1))
    first = policy.inputs.global_model.weight  # 128 x 6: orthogonal columns of norm sqrt 2
    torch.testing.assert_close(first.norm(dim=0), torch.full((first.shape[1],), 2 ** 0.5))
    for conv in policy.convs:  # the GCN layers too: orthogonal, gain sqrt 2, zero biases
        w = conv.lin.weight  # [256, in]: orthonormal columns times sqrt 2
        torch.testing.assert_close(w.T @ w, 2 * torch.eye(w.shape[1]), atol=1e-4, rtol=0)
        assert not conv.bias.any()
    assert policy.log_std.numel() == 1  # one learned standard deviation for every joint


def test_the_papers_learning_rate_rule():
    optimizer = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    decay = HeldLinearDecay(lr=2.5e-4, total=1000)
    rates = {frames: decay.rate(frames) for frames in (0, 250, 500, 1000)}
    assert rates == pytest.approx({0: 2.5e-4, 250: 2.5e-4, 500: 2.5e-4 * 0.75, 1000: 2.5e-4 * 0.25})
    decay.apply(optimizer, 500)
    assert optimizer.param_groups[0]["lr"] == pytest.approx(2.5e-4 * 0.75)


def test_the_encoder_training_hook_trains_on_the_batchs_images_and_keeps_its_state(gl):
    env = reach_env("planar")
    actor, _ = make_reach_actor_critic("cnn-gn", env)
    encoder = reach_encoder(actor)
    batch = env.rollout(20, break_when_any_done=False)
    hook = EncoderTraining(EncoderStep(encoder, TargetHead()), radius=1.0, epochs=2, minibatch_size=16)
    before = [p.detach().clone() for p in encoder.parameters()]
    hook.keep(batch)
    hook.train()
    assert hook.log()["train/encoder_loss"] > 0
    assert any(not torch.equal(a, b) for a, b in zip(before, encoder.parameters()))
    state = hook.state_dict()
    assert state["optimizer"]["state"]  # Adam's moments, for a resumed run
    with pytest.raises(ValueError, match="need epochs >= 0, minibatch_size >= 1"):
        EncoderTraining(hook.step, radius=1.0, minibatch_size=0)
    env.close()


def test_reach_evaluation_and_load_run_rebuild_a_whole_policy(gl, tmp_path):
    env = reach_env("planar")
    actor, critic = make_reach_actor_critic("cnn-gn", env)
    head, three = TargetHead(), reach_env("planar", num_envs=3)
    out = reach_evaluation(three, actor, encoder=reach_encoder(actor), head=head, max_steps=10)
    three.close()
    assert out["episodes"] == 3 and 0 <= out["success_rate"] <= 1 and out["images"] == 30
    assert out["encoder_mse"] > 0 and out["mean_predictor_mse"] > 0
    # A checkpoint of the whole actor is a whole policy: load_run rebuilds it, encoder included.
    save_checkpoint({"agent": agent_spec(env, actor, critic), "actor": actor.state_dict(),
                     "critic": critic.state_dict(), "normalizer": {}}, tmp_path / "checkpoint.pt")
    run = load_run(tmp_path, num_envs=2, seed=3)
    td = run.env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(run.actor(td.clone())["loc"], actor(td.clone())["loc"])
    for a, b in zip(reach_encoder(run.actor).parameters(), reach_encoder(actor).parameters()):
        assert torch.equal(a, b)


def test_the_study_measures():
    from gnnpolicy.training.study import last_frames_mean, mean_curve

    curve = [(100, 0.0, 1.0), (200, 10.0, 2.0), (300, 20.0, 2.0), (320, 30.0, 4.0)]
    mean, std = last_frames_mean(curve, 150)  # the points after 170: 200, 300 and 320
    assert mean == pytest.approx(20.0)
    assert std == pytest.approx(((4 + 4 + 16) / 3 + 200 / 3) ** 0.5)
    assert last_frames_mean(curve, 1) == (30.0, 4.0)  # only the last point
    other = [(200, 20.0, 0.0), (300, 30.0, 0.0), (320, 10.0, 0.0)]
    assert mean_curve([curve, other]) == [(200, 15.0, 5.0), (300, 25.0, 5.0), (320, 20.0, 10.0)]
    assert mean_curve([curve]) == curve


def test_reach_evaluation_measures_the_encoders_error_in_normalised_units_and_metres(gl):
    class Zero(torch.nn.Module):  # predicts the centre of the disc, whatever the image
        def forward(self, features):
            return torch.zeros(*features.shape[:-1], 2)

    env = reach_env("planar", num_envs=4)
    actor, _ = make_reach_actor_critic("cnn-gn", env)
    out = reach_evaluation(env, actor, encoder=reach_encoder(actor), head=Zero(), radius=2.0, max_steps=5)
    env.close()
    env = reach_env("planar", num_envs=4)  # the same episodes again, for their targets
    labels = env.reset()["target"] / 2.0  # the arm's targets do not move within an episode
    env.close()
    assert out["images"] == 20
    assert out["encoder_mse"] == pytest.approx(labels.pow(2).mean().item(), rel=1e-5)
    assert out["mean_predictor_mse"] == pytest.approx((labels - labels.mean(0)).pow(2).mean().item(), rel=1e-5)
    assert out["encoder_rmse_m"] == pytest.approx((2 * out["encoder_mse"]) ** 0.5 * 2.0)
