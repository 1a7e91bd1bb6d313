"""The reaching tasks (gnnpolicy/PlanarReach-v0, gnnpolicy/ArmReach-v0): images, kinematics, reward,
time limit, a scripted controller, graphs, checkers, the batched env and bad input."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from gymnasium.utils.env_checker import check_env
from torchrl.envs.utils import check_env_specs

import gnnpolicy
from gnnpolicy.envs.reach import ArmReachEnv, PlanarReachEnv
from gnnpolicy.robots.reach_xml import IIWA_FLANGE, IIWA_JOINTS

IDS = ["gnnpolicy/PlanarReach-v0", "gnnpolicy/ArmReach-v0"]


def planar_ik(env):
    """Joint velocities toward the analytic inverse kinematics of the target (the nearer elbow),
    the angles within the joints' +-pi."""
    l1, l2 = env.links
    x, y = env.target
    c2 = np.clip((x * x + y * y - l1 * l1 - l2 * l2) / (2 * l1 * l2), -1, 1)
    steps = []
    for sign in (1, -1):
        q2 = sign * np.arccos(c2)
        q1 = np.arctan2(y, x) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
        goal = np.angle(np.exp(1j * np.array([q1, q2])))  # in (-pi, pi]
        steps.append(goal - env.data.qpos[:2])
    return np.clip(3 * min(steps, key=lambda d: np.abs(d).sum()), -1, 1)


def arm_dls(env):
    """Damped least squares on the end effector's position over the six commanded joints."""
    jac = np.zeros((3, env.model.nv))
    mujoco.mj_jacSite(env.model, env.data, jac, None, env.model.site("end_effector").id)
    j = jac[:, :6]
    error = np.array([*env.target, 0.0]) - env.end_effector
    return np.clip(j.T @ np.linalg.solve(j @ j.T + 0.01 * np.eye(3), 2 * error), env.action_space.low,
                   env.action_space.high)


@pytest.mark.parametrize("env_id,controller,joints", [(IDS[0], planar_ik, 4), (IDS[1], arm_dls, 15)])
def test_observations_and_a_scripted_controller_reaches_most_targets(gl, env_id, controller, joints):
    env = gym.make(env_id)
    obs, _ = env.reset(seed=0)
    assert obs["pixels"].shape == (100, 100, 1) and obs["pixels"].dtype == np.uint8
    assert obs["joints"].shape == (joints,) and obs["target"].shape == (2,)
    reached, returns = 0, []
    for episode in range(8):
        env.reset(seed=episode)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(controller(env.unwrapped))
            total += reward
            done = terminated or truncated
        reached += terminated
        returns.append(total)
    assert reached >= 7, returns
    env.close()


@pytest.mark.parametrize("env_class,target,action", [(PlanarReachEnv, (0.3, -0.6), 1.0), (ArmReachEnv, (-0.3, -0.6), 1.0)])
def test_images_show_the_arm_and_the_target(gl, env_class, target, action):
    env = env_class()
    env.reset(seed=0, options={"target": (-0.4, 0.45)})
    before = env.pixels().astype(int)
    for _ in range(3):
        env.step(np.full(env.action_space.shape, action, dtype=np.float32))
    moved = env.pixels().astype(int)
    assert np.abs(moved - before).sum() > 0  # the arm moved
    env.set_target(target)
    after = env.pixels().astype(int)
    assert np.abs(after - moved).sum() > 0  # the target moved
    # the target's pixel (through the top camera, which sees +-1.1 m) is brighter than the floor's
    half = 1.1
    row, col = int((half - target[1]) / (2 * half) * 100), int((target[0] + half) / (2 * half) * 100)
    assert after[row, col, 0] > after[2, 2, 0] + 50
    assert env.model.vis.global_.offwidth == 100 and env.model.vis.quality.offsamples == 0  # the buffer is the image
    env.close()


def test_end_effector_is_the_forward_kinematics_of_the_joint_angles():
    planar = PlanarReachEnv(pixels=False)
    planar.reset(seed=1)
    for _ in range(5):
        planar.step(planar.action_space.sample())
        np.testing.assert_allclose(planar.end_effector[:2], planar.end_effector_fk, atol=1e-9)
    arm = ArmReachEnv(pixels=False)
    arm.reset(seed=1)
    # the iiwa 14's published chain: 0.36 + 0.42 + 0.40 + 0.081 + 0.045 m straight up at q = 0
    arm.set_state(np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(arm.end_effector, [0, 0, 1.306], atol=1e-9)
    arm.set_state(np.array(arm.HOME), np.zeros(6))  # home: (0, pi/4, 0, -pi/2, 0, 0)
    np.testing.assert_allclose(arm.end_effector, [0.6689, 0, 0.2850], atol=1e-4)
    for _ in range(5):
        arm.step(arm.action_space.sample())
    position, rotation = np.zeros(3), np.eye(3)
    for (offset, axis, _), q in zip(IIWA_JOINTS, [*arm.data.qpos, 0.0]):  # joint 7 locked at 0
        position = position + rotation @ np.array([0, 0, offset])
        axis = np.array([float(a) for a in axis.split()])
        rotation = rotation @ _rotation(axis, q)
    position = position + rotation @ np.array([0, 0, IIWA_FLANGE])
    np.testing.assert_allclose(arm.end_effector, position, atol=1e-9)
    assert arm.observation_space["joints"].shape == (15,)
    np.testing.assert_allclose(arm._numeric()["joints"][12:], arm.end_effector)


def _rotation(axis, angle):
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


@pytest.mark.parametrize("env_class,controller,bonus", [(PlanarReachEnv, planar_ik, 300.0), (ArmReachEnv, arm_dls, 10.0)])
def test_reaching_gives_the_bonus_and_ends_the_episode(env_class, controller, bonus):
    env = env_class(pixels=False)
    env.reset(seed=0)
    for _ in range(200):
        _, reward, terminated, truncated, info = env.step(controller(env))
        assert not truncated  # the time limit is Gymnasium's registration (next test)
        if terminated:
            break
        assert reward == pytest.approx(-info["distance"]) and info["distance"] > env.THRESHOLD
    assert terminated and info["is_success"] and info["distance"] <= env.THRESHOLD
    assert reward == pytest.approx(bonus - info["distance"])


@pytest.mark.parametrize("env_id,limit", [(IDS[0], 300), (IDS[1], 500)])
def test_the_time_limit_truncates(env_id, limit):
    assert gym.spec(env_id).max_episode_steps == limit
    registered = gnnpolicy.make_env(env_id, num_envs=1, normalize=None, pixels=False)
    assert registered.base_env.max_episode_steps == limit  # make_env applies the registered limit
    registered.close()
    env = gnnpolicy.make_env(env_id, num_envs=2, seed=0, max_episode_steps=4, normalize=None, pixels=False)
    td = env.rollout(4, break_when_any_done=False)
    assert td["next", "truncated"][:, -1].all() and not td["next", "terminated"].any()
    env.close()


@pytest.mark.parametrize("env_id,joints", [(IDS[0], 2), (IDS[1], 6)])
def test_the_graphs_of_both_arms(env_id, joints):
    graph = gnnpolicy.make_graph(env_id, self_loops=True, broadcast_from="last")
    # a root for the fixed base, then one node per commanded joint, the last one the end's
    assert graph.node_names == ("root", *(f"joint_{i}" for i in range(1, joints + 1)))
    assert graph.num_actions == joints and graph.actuator_nodes.tolist() == list(range(1, joints + 1))
    edges = set(map(tuple, graph.edge_index.T.tolist()))
    assert all((n, n) in edges for n in range(graph.num_nodes))  # self loops
    last = graph.num_nodes - 1
    assert all((last, n) in edges for n in range(graph.num_nodes) if n != last)  # from the last joint
    assert (1, 2) in edges and (2, 1) in edges  # the chain
    env = gnnpolicy.make_env(env_id, num_envs=1, normalize=None, pixels=False)
    per_node = 5 if joints == 6 else 2  # angle, velocity (and the end effector's x, y, z)
    assert env.obs_map.mask.sum(1).tolist() == [0] + [per_node] * joints
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_the_env_checkers_pass(gl, env_id):
    check_env(gym.make(env_id).unwrapped, skip_render_check=True)
    env = gnnpolicy.make_env(env_id, num_envs=3, seed=0)
    check_env_specs(env)
    td = env.rollout(3, break_when_any_done=False)
    assert td["next", "pixels"].shape == (3, 3, 100, 100, 1) and td["next", "pixels"].dtype == torch.uint8
    assert {"joints", "target", "state", "node_obs"} <= set(td["next"].keys())
    actor = gnnpolicy.make_ggnn_actor(env)
    assert actor(env.reset())["action"].shape == (3, env.graph.num_actions)
    env.close()
    rgb = gym.make(env_id, render_mode="rgb_array", width=64, height=48)
    rgb.reset(seed=0)
    assert rgb.render().shape == (48, 64, 3)
    rgb.close()


def test_the_batched_env_renders_on_its_threads_and_resumes_its_targets(gl):
    env = gnnpolicy.make_env(IDS[0], num_envs=4, seed=0, num_threads=2, normalize=None)
    td = env.rollout(2, break_when_any_done=False)
    assert len(env.base_env._renderers) == 2  # this thread's and the worker's
    single = PlanarReachEnv()
    single.set_state(env.base_env.envs[3].data.qpos.copy(), env.base_env.envs[3].data.qvel.copy())
    single.set_target(env.base_env.envs[3].target)
    assert torch.equal(td["next", "pixels"][3, -1], torch.from_numpy(single.pixels()))  # a worker thread's image
    state = env.base_env.get_sim_state()
    targets = [e.target.copy() for e in env.base_env.envs]
    env.reset()
    env.base_env.set_sim_state(state)
    assert all(np.array_equal(e.target, t) for e, t in zip(env.base_env.envs, targets))
    env.close()
    single.close()


@pytest.mark.parametrize("env_id, pixels", [(IDS[0], False), (IDS[1], False), (IDS[0], True), (IDS[1], True)])
def test_the_batched_physics_steps_each_copy_as_its_own_env_would(env_id, pixels, request):
    """All copies step in one mujoco.batch call; each one's observation, reward and termination
    equal its own env's step for step, bit for bit (warm start included), through a reset and a
    state restore taken while the copies' MjData lagged, and a copy's MjData read through
    ``envs`` is the current one."""
    if pixels:
        request.getfixturevalue("gl")
    env = gnnpolicy.make_env(env_id, num_envs=3, seed=0, num_threads=2, normalize=None, pixels=pixels)
    base = env.base_env
    td = env.reset()
    singles = [type(base.envs[0])(pixels=pixels) for _ in range(3)]

    def copy_state(i):
        singles[i].set_state(base.envs[i].data.qpos.copy(), base.envs[i].data.qvel.copy())
        singles[i].set_target(base.envs[i].target)

    for i, single in enumerate(singles):
        single.reset(seed=0)
        copy_state(i)
    rng = np.random.default_rng(0)
    low, high = base.action_spec.space.low[0].numpy(), base.action_spec.space.high[0].numpy()
    for t in range(40):
        actions = rng.uniform(1.5 * low, 1.5 * high, size=(3, len(low)))  # beyond the bounds too: both clip
        if t == 20:  # copy 1 starts again, and so does its own env
            env.reset(TensorDict({"_reset": torch.tensor([[False], [True], [False]])}, [3]))
            copy_state(1)
        if t == 30:  # a checkpoint taken without a read of the copies since t = 20, restored after more steps
            state = base.get_sim_state()
            env.rollout(3, break_when_any_done=False)
            base.set_sim_state(state)
        td["action"] = torch.from_numpy(actions).float()
        out = env.step(td)["next"]
        for i, single in enumerate(singles):
            obs, reward, terminated, _, _ = single.step(actions[i].astype(np.float32))
            for key in ("joints", "target", "state") + (("pixels",) if pixels else ()):
                assert torch.equal(out[key][i], torch.from_numpy(obs[key]).to(out[key].dtype)), (t, i, key)
            assert out["reward"][i, 0].item() == np.float32(reward) and out["terminated"][i, 0].item() == terminated
            if t in (9, 39):
                assert np.array_equal(base.envs[i].data.qpos, single.data.qpos)
                assert np.array_equal(base.envs[i].data.site_xpos, single.data.site_xpos)
    env.close()


def test_what_is_written_to_a_batched_copy_is_what_it_steps_from():
    env = gnnpolicy.make_env(IDS[0], num_envs=2, seed=0, normalize=None, pixels=False)
    td = env.reset()
    env.rollout(2, break_when_any_done=False)
    copy = env.base_env.envs[1]
    copy.set_target((0.3, -0.4))
    copy.set_state(np.array([0.5, -0.5]), np.zeros(2))
    out = env.step(td.set("action", torch.zeros(2, 2)))["next"]
    assert out["target"][1].tolist() == pytest.approx([0.3, -0.4])
    assert out["joints"][1, :2].tolist() == pytest.approx([0.5, -0.5], abs=1e-3)  # 0.05 s at rest
    env.close()


def test_targets_are_never_reached_at_the_start():
    for env in (PlanarReachEnv(pixels=False), ArmReachEnv(pixels=False)):
        for seed in range(200):
            env.reset(seed=seed)
            assert env.distance() > env.THRESHOLD


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="image_size must be a positive integer"):
        PlanarReachEnv(image_size=0)
    env = PlanarReachEnv(pixels=False)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"target \[2.0, 0.0\] is outside the arm's reach: within 1.00 m"):
        env.set_target((2.0, 0.0))
    with pytest.raises(ValueError, match="outside the arm's reach: on the ground 0.35 to 0.85 m"):
        ArmReachEnv(pixels=False).reset(seed=0, options={"target": (0.1, 0.0)})
    with pytest.raises(ValueError, match="unknown env id 'gnnpolicy/PlanarReach-v9'.*PlanarReach-v0"):
        gnnpolicy.make_env("gnnpolicy/PlanarReach-v9")


def test_no_gl_backend_names_mujoco_gl(monkeypatch):
    def fail(*args, **kwargs):
        raise mujoco.FatalError("an OpenGL platform library has not been loaded")

    monkeypatch.setattr(mujoco.Renderer, "__init__", fail)
    env = PlanarReachEnv()
    with pytest.raises(RuntimeError, match="no off-screen GL context.*MUJOCO_GL"):
        env.reset(seed=0)


def test_a_video_of_the_batched_env_without_images_shows_the_arm_move(gl, tmp_path):
    """The copies' MjData lag the batch between reads; the video reads them through ``envs``."""
    from torchrl.record.loggers import CSVLogger

    from gnnpolicy.training.video import record_episode

    env = gnnpolicy.make_env(IDS[0], num_envs=1, normalize=None, seed=0, pixels=False)
    frames = record_episode(env, lambda td: td.set("action", torch.ones(1, 2)), CSVLogger("v", log_dir=str(tmp_path)),
                            max_steps=10, width=64, height=48)
    video = torch.load(tmp_path / "v" / "videos" / "eval_video_0.pt")
    assert frames == 11 and video.shape == (1, 11, 3, 48, 64)
    assert (video[0, 0].float() - video[0, -1].float()).abs().mean() > 1, "the arm moved"
    env.close()
