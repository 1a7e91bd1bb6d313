"""One policy for many bodies: robots of several sizes in one batch, padded (gnnpolicy.factories.mixed_env)."""

from pathlib import Path

import pytest
import torch
from tensordict.nn import InteractionType, set_interaction_type
from torchrl.envs.utils import check_env_specs

import gnnpolicy
from gnnpolicy.envs import CP_DISABLED_LEGS
from gnnpolicy.modules.mixed_ggnn import make_mixed_actor_critic
from gnnpolicy.training.zero_shot import robot_spec, zero_shot
from gnnpolicy.training import import_recipe, load_checkpoint

from test_recipe import scalars, tiny

ROOT = Path(__file__).resolve().parents[1]
BODIES = [{"num_legs": 4}, {"num_legs": 6}, {"num_legs": 8, "disabled_legs": CP_DISABLED_LEGS}]


@pytest.fixture(scope="module")
def mixed():
    env = gnnpolicy.make_mixed_env("gnnpolicy/Centipede-v0", BODIES, 5, seed=0)
    yield env
    env.close()


def test_the_batch_pads_each_robot_to_the_largest_with_its_own_graph(mixed):
    check_env_specs(mixed)
    td = mixed.reset()
    robots = mixed.robots
    assert [r.robot_name for r in robots] == ["Centipede-4", "Centipede-6", "CpCentipede-8"]
    assert [len(range(*rows.indices(5))) for rows in mixed.base_env.rows] == [2, 2, 1]  # split as evenly as it goes
    n, a = 23, 18  # Centipede-8's nodes; CpCentipede-8 has the most motors (its back legs' removed)
    assert td["node_obs"].shape == (5, n, 17) and mixed.action_spec.shape == (5, a)
    for j, robot in enumerate(robots):
        rows, graph = mixed.base_env.rows[j], robot.graph
        mask = td["node_mask"][rows]
        assert mask.sum(-1).tolist() == [graph.num_nodes] * mask.shape[0]
        assert (td["node_obs"][rows][~mask] == 0).all()  # padding nodes carry zeros
        assert td["node_type"][rows][:, : graph.num_nodes].eq(graph.node_type).all()
        assert td["action_mask"][rows].sum(-1).tolist() == [graph.num_actions] * mask.shape[0]
        adjacency = graph.message_adjacency()[list(mixed.edge_types)]
        assert torch.equal(td["adjacency"][rows][0, :, : graph.num_nodes, : graph.num_nodes], adjacency)
        assert td["adjacency"][rows][0, :, graph.num_nodes:].abs().sum() == 0  # no edges at padding nodes
        assert td["body"][rows].flatten().tolist() == [j] * mask.shape[0]


def test_a_mixed_batch_gives_each_robot_the_actions_of_its_graph_alone(mixed):
    torch.manual_seed(0)
    actor, critic = make_mixed_actor_critic("ggnn", mixed, "ggnn", critic_kwargs={"num_steps": 2})
    td = mixed.rollout(30, actor, break_when_any_done=False)[:, -1]
    with set_interaction_type(InteractionType.DETERMINISTIC):
        out = critic(actor(td.clone()))
    for j, robot in enumerate(mixed.robots):
        single = gnnpolicy.make_ggnn_actor(robot)
        single.load_state_dict(actor.state_dict())  # the same parameters under the same names
        single_critic = gnnpolicy.make_ggnn_critic(robot, num_steps=2)
        single_critic.load_state_dict(critic.state_dict())
        rows, n, nu = mixed.base_env.rows[j], robot.graph.num_nodes, robot.graph.num_actions
        own = td[rows].select("node_obs", "node_type", "node_actuated").clone()
        own = own.apply(lambda x: x[:, :n])  # the robot's own nodes
        with set_interaction_type(InteractionType.DETERMINISTIC):
            alone = single_critic(single(own))
        torch.testing.assert_close(out["loc"][rows, :nu], alone["loc"], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(out["scale"][rows, :nu], alone["scale"])
        torch.testing.assert_close(out["action"][rows, :nu], alone["action"], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(out["state_value"][rows], alone["state_value"], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("distribution", ["normal", "tanh_normal"])
def test_padded_actions_add_nothing_to_the_policy_gradient(mixed, distribution):
    actor, _ = make_mixed_actor_critic("ggnn", mixed, "ggnn", actor_kwargs={"distribution": distribution})
    td = actor(mixed.reset())
    mask = td["action_mask"]
    assert (~mask).any()
    dist = actor.get_dist(td)
    if distribution == "normal":
        log_prob = dist.base_dist.log_prob(td["action"])  # per action entry
    else:  # the Gaussian before the squash, per entry
        log_prob = torch.distributions.Normal(td["loc"], td["scale"]).log_prob(torch.randn_like(td["loc"]))
    params = [p for p in actor.parameters() if p.requires_grad]
    grads = torch.autograd.grad(log_prob[~mask].sum(), params, allow_unused=True, retain_graph=True)
    assert all(g is None or g.abs().max() == 0 for g in grads)
    grads = torch.autograd.grad(log_prob[mask].sum(), params, allow_unused=True)
    assert any(g is not None and g.abs().max() > 0 for g in grads)


def test_the_robots_share_one_set_of_per_type_statistics(mixed):
    before = mixed.normalizer.count[0].item()
    mixed.rollout(5, break_when_any_done=False)
    first = mixed.robots[0].normalizer.statistics()
    for robot in mixed.robots[1:]:
        for name, tensor in robot.normalizer.statistics().items():
            assert tensor is first[name]
    assert first["count"][0].item() - before == 5 * 6  # one root per copy: 5 copies, the reset and 5 steps


def test_freezing_and_loading_statistics_reach_every_robot():
    env = gnnpolicy.make_mixed_env("gnnpolicy/Centipede-v0", BODIES[:2], 2, seed=0)
    env.rollout(3, break_when_any_done=False)
    env.normalizer.freeze()
    counts = env.normalizer.count.clone()
    env.rollout(3, break_when_any_done=False)
    assert torch.equal(env.normalizer.count, counts)  # no robot updated them
    td = env.reset()
    shifted = {k: v.clone() for k, v in env.normalizer.state_dict().items()}
    shifted["mean"] += 100.0
    env.normalizer.load_state_dict(shifted)
    after = env.reset()
    for rows in env.base_env.rows:  # every robot normalises with the loaded statistics
        mask = td["node_mask"][rows]
        assert not torch.allclose(after["node_obs"][rows][mask], td["node_obs"][rows][mask])
        assert (after["node_obs"][rows][mask] <= -4.99).float().mean() > 0.5  # far below: clipped
    env.normalizer.unfreeze()
    env.rollout(2, break_when_any_done=False)
    assert (env.normalizer.count > counts).all()
    env.close()


def test_sim_state_round_trip_steps_the_same(mixed):
    mixed.set_seed(3)
    td = mixed.reset()
    state = mixed.base_env.get_sim_state()
    stats_dict = {k: v.clone() for k, v in mixed.normalizer.state_dict().items()}
    actions = [mixed.action_spec.rand() for _ in range(4)]

    def run():
        out, cur = [], td.clone()
        for action in actions:
            cur["action"] = action
            step, cur = mixed.step_and_maybe_reset(cur)
            out.append(step["next", "node_obs"])
        return torch.stack(out)

    first = run()
    # a fresh env given the saved state (and the statistics the checkpoint keeps) goes on the same
    fresh = gnnpolicy.make_mixed_env("gnnpolicy/Centipede-v0", BODIES, 5, seed=99)
    fresh.reset()
    fresh.base_env.set_sim_state(state)
    fresh.normalizer.load_state_dict(stats_dict)
    cur, out = td.clone(), []
    for action in actions:
        cur["action"] = action
        step, cur = fresh.step_and_maybe_reset(cur)
        out.append(step["next", "node_obs"])
    torch.testing.assert_close(torch.stack(out), first, rtol=0, atol=0)
    # the robots' last outputs came back too: a reset of robot 0 alone leaves the others' rows as saved
    fresh.base_env.set_sim_state(state)
    reset = torch.zeros(5, 1, dtype=torch.bool)
    reset[mixed.base_env.rows[0]] = True
    again = fresh.reset(td.clone().set("_reset", reset))
    others = slice(mixed.base_env.rows[1].start, 5)
    torch.testing.assert_close(again["node_obs"][others], td["node_obs"][others], rtol=0, atol=0)
    fresh.close()


def test_mixed_env_errors():
    with pytest.raises(ValueError, match="per-element statistics belong to one robot"):
        gnnpolicy.make_mixed_env("gnnpolicy/Centipede-v0", BODIES, 3, normalize="element")
    with pytest.raises(ValueError, match="at least one copy of each of the 3 robots"):
        gnnpolicy.make_mixed_env("gnnpolicy/Centipede-v0", BODIES, 2)
    env = gnnpolicy.make_mixed_env("gnnpolicy/Centipede-v0", BODIES[:2], 2, normalize=None)
    with pytest.raises(ValueError, match="need a GGNN actor and critic"):
        make_mixed_actor_critic("ggnn", env, "mlp")
    with pytest.raises(TypeError, match="takes an env made by gnnpolicy.make_mixed_env"):
        make_mixed_actor_critic("ggnn", gnnpolicy.make_env("gnnpolicy/Centipede-4-v0", 1))
    with pytest.raises(TypeError, match="builds a network for one robot; this env steps several"):
        gnnpolicy.make_actor_critic("ggnn", env, "ggnn")
    actor, _ = make_mixed_actor_critic("ggnn", env, "ggnn")
    td = env.reset()
    td["node_obs"] = td["node_obs"][:, :11]
    with pytest.raises(ValueError, match="padded to 17 nodes of 17 features"):
        actor(td)
    env.close()


def recipe():
    return import_recipe(ROOT / "recipes" / "ppo_centipede.py")


def test_the_recipe_trains_one_policy_on_several_sizes_resumes_and_transfers(tmp_path, killed_after_checkpoint):
    r = recipe()
    args = lambda d, total: tiny(d, total, "env.legs=[6,4]", "env.num_envs=4", "env.eval_envs=2",  # noqa: E731
                                 "eval.final_episodes=2")
    summary = r.main(args(tmp_path / "whole", 384))
    assert summary["robot"] == "Centipede-4+6" and summary["critic"] == "ggnn"
    assert set(summary["eval_by_robot"]) == {"Centipede-4", "Centipede-6"}
    for name in ("Centipede-4", "Centipede-6"):  # each robot's evaluations during training, logged
        assert [f for f, _ in scalars(tmp_path / "whole", f"eval/return_mean_{name}")] == [128, 256, 384]
    spec = load_checkpoint(tmp_path / "whole")["agent"]
    assert spec["bodies"] == [{"num_legs": 4}, {"num_legs": 6}] and spec["normalize"] == "node_type"

    with killed_after_checkpoint(256):
        r.main(args(tmp_path / "killed", 384))
    r.main([f"resume={tmp_path / 'killed'}"])
    for name in ("train/loss_objective", "train/loss_critic", "train/episode_reward", "eval/return_mean"):
        assert scalars(tmp_path / "killed", name) == scalars(tmp_path / "whole", name), name

    # the policy of the mix moves to a robot it never saw
    run = gnnpolicy.load_run(tmp_path / "whole")
    result = zero_shot(run, robot_spec(run.checkpoint["agent"], *gnnpolicy.training.centipede(10)[:2]), episodes=2,
                       max_steps=10)
    assert result["episodes"] == 2
    # and fine-tunes on one robot from it (init=), its GGNN critic and statistics carried over
    tuned = r.main(tiny(tmp_path / "tuned", 128, "env.legs=8", f"init={tmp_path / 'whole'}"))
    assert tuned["robot"] == "Centipede-8" and tuned["critic"] == "ggnn" and tuned["frames"] == 128
    env10 = gnnpolicy.make_env("gnnpolicy/Centipede-10-v0", 2, normalize="node_type")
    actor10 = gnnpolicy.transfer_policy(run.actor, env10, normalizer=run.normalizer)
    assert actor10(env10.reset())["action"].shape == (2, 28)
    env10.close()
    run.env.close()


@pytest.mark.parametrize("given,message", [
    (["model=mlp"], "train a GGNN actor and critic"),
    (["critic=mlp"], "train a GGNN actor and critic"),
    (["env.normalize=element"], "env.normalize=node_type or none"),
    (["eval.video=true"], "eval.video=true records one robot"),
    (["env.disabled=[true]"], "one disabled flag for all or one per robot"),
    (["env.disabled=[1,0]"], "true, false, or one of them per robot"),
    (["env.eval_envs=1"], "env.eval_envs=1: .* needs at least one copy of each of its 2 robots"),
    (["eval.final_episodes=1"], "eval.final_episodes=1: .* needs at least one copy"),
    (["env.num_envs=2", "collector.workers=2"], "env.num_envs=2: .* robots per collector worker"),
])
def test_the_recipe_refuses_what_several_robots_cannot_do(tmp_path, given, message):
    with pytest.raises(ValueError, match=message):
        recipe().main(tiny(tmp_path, 128, "env.legs=[4,6]", *given))


def test_a_list_of_disabled_flags_needs_a_list_of_legs(tmp_path):
    with pytest.raises(ValueError, match=r"env.disabled=\[False\]: true or false \(a list only with a list of legs\)"):
        recipe().main(tiny(tmp_path, 128, "env.legs=8", "env.disabled=[false]"))


def test_collector_workers_put_every_robot_into_the_one_set_of_statistics(tmp_path):
    summary = recipe().main(tiny(tmp_path, 256, "env.legs=[4,6]", "collector.workers=2", "env.num_envs=4"))
    assert summary["frames"] == 256
    # every robot of both workers (4 copies, one root node each: 256 steps and at least 4 resets)
    assert load_checkpoint(tmp_path)["normalizer"]["count"][0].item() >= 256 + 4
