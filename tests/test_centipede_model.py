"""Model facts of the generated Centipede robots, against docs/robots.md (NerveNet's Centipede)."""

import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import gnnpolicy  # noqa: F401  (registers the envs)
from gnnpolicy.envs import CENTIPEDE_LEGS, CentipedeEnv
from gnnpolicy.robots import centipede_xml

SIZES = {4: (17, 16, 10, 97), 6: (23, 22, 16, 139), 8: (29, 28, 22, 181), 10: (35, 34, 28, 223)}


def model(n, disabled=()):
    return mujoco.MjModel.from_xml_string(centipede_xml(n, disabled))


@pytest.mark.parametrize("n", sorted(SIZES))
def test_sizes(n):
    nq, nv, nu, obs = SIZES[n]
    m = model(n)
    assert (m.nq, m.nv, m.nu) == (nq, nv, nu)
    assert 2 * n + 2 * (n // 2 - 1) == nu
    assert CentipedeEnv(n).observation_space.shape == (obs,)
    assert 13 + 16 * n + 10 * math.ceil(n / 2) == obs


def test_masses_and_total():
    m = model(6)
    assert m.body("torso_0").mass[0] == pytest.approx(6.545, abs=1e-3)
    assert m.body("torso_2").mass[0] == pytest.approx(6.545, abs=1e-3)
    assert m.body("legbody_3").mass[0] == pytest.approx(0.1944, abs=1e-4)
    assert m.body("frontFoot_5").mass[0] == pytest.approx(0.3552, abs=1e-4)
    assert m.body_mass.sum() == pytest.approx(22.932, abs=1e-3)


def test_joints_axes_ranges():
    m = model(6)
    deg = np.pi / 180
    assert m.joint("root").type == mujoco.mjtJoint.mjJNT_FREE
    np.testing.assert_allclose(m.joint("body_1").range, [-20 * deg, 20 * deg])
    np.testing.assert_allclose(m.joint("bodyupdown_2").range, [-10 * deg, 30 * deg])
    np.testing.assert_allclose(m.joint("bodyupdown_2").axis, [0, 1, 0])
    np.testing.assert_allclose(m.joint("lefthip_4").range, [-40 * deg, 40 * deg])
    np.testing.assert_allclose(m.joint("ankle_0").axis, [1, 0, 0])  # left leg: axis (-s,0,0), s=-1
    np.testing.assert_allclose(m.joint("ankle_1").axis, [-1, 0, 0])
    np.testing.assert_allclose(m.joint("ankle_3").range, [30 * deg, 100 * deg])
    assert m.joint("ankle_3").armature[0] == 1 and m.joint("ankle_3").damping[0] == 1
    assert m.joint("root").armature[0] == 0 and m.joint("root").damping[0] == 0
    np.testing.assert_allclose(m.joint("body_1").pos, [-0.25, 0, 0])
    np.testing.assert_allclose(m.body("torso_1").pos, [0.5, 0, 0])
    np.testing.assert_allclose(m.body("torso_0").pos, [0, 0, 0.75])
    np.testing.assert_allclose(m.body("legbody_1").pos, [0, 0.28, 0])
    np.testing.assert_allclose(m.body("frontFoot_0").pos, [0, -0.28, 0])


def test_options_and_contacts():
    m = model(6)
    assert m.opt.timestep == 0.01
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    floor = m.geom("floor")
    assert floor.conaffinity[0] == 1
    robot = [g for g in range(m.ngeom) if g != floor.id]
    assert (m.geom_conaffinity[robot] == 0).all()
    np.testing.assert_allclose(m.geom_friction[robot[0]], [1.5, 0.1, 0.1])
    assert m.geom_margin[robot[0]] == pytest.approx(0.01)


def test_actuator_order_and_gears():
    m = model(6)
    names = [m.actuator(a).name for a in range(m.nu)]
    assert names == [
        "lefthip_0", "ankle_0", "righthip_1", "ankle_1", "lefthip_2", "ankle_2", "righthip_3",
        "ankle_3", "body_1", "bodyupdown_1", "lefthip_4", "ankle_4", "righthip_5", "ankle_5",
        "body_2", "bodyupdown_2",
    ]
    gears = {m.actuator(a).name: m.actuator_gear[a, 0] for a in range(m.nu)}
    assert gears["lefthip_2"] == 150 and gears["ankle_5"] == 150 and gears["body_2"] == 100
    np.testing.assert_allclose(m.actuator_ctrlrange, np.tile([-1.0, 1.0], (m.nu, 1)))


@pytest.mark.parametrize("n,nu", [(6, 12), (8, 18)])
def test_cp_centipede_removes_back_leg_motors(n, nu):
    m = model(n, (0, 1))
    assert m.nu == nu
    assert m.njnt == model(n).njnt  # the legs stay, passive
    names = {m.actuator(a).name for a in range(m.nu)}
    assert not names & {"lefthip_0", "ankle_0", "righthip_1", "ankle_1"}


def test_odd_leg_count():
    m = model(5)
    assert m.nbody == 1 + 3 + 10
    assert m.nu == 2 * 5 + 4  # every body joint is actuated


def test_reset_is_healthy_and_noisy():
    env = CentipedeEnv(6)
    obs0, _ = env.reset(seed=0)
    obs1, _ = env.reset(seed=1)
    assert not np.allclose(obs0, obs1)
    z = env.data.xpos[env._torso_ids, 2]
    assert ((z > 0.35) & (z < 1.15)).all()
    assert np.abs(obs0[:1] - 0.75).max() <= 0.1 + 1e-9  # qpos z = 0.75 + U(-0.1, 0.1)


def test_step_reward_terms_and_contacts():
    env = CentipedeEnv(6)
    env.reset(seed=0)
    for _ in range(20):  # let it fall onto the floor
        obs, reward, terminated, truncated, info = env.step(np.zeros(16))
    cfrc = obs[43:]
    assert np.abs(cfrc).max() > 0, "contact forces stay zero without mj_rnePostConstraint"
    assert np.abs(cfrc).max() <= 1.0
    contact_cost = 2e-3 / 6 * float(np.square(cfrc).sum())
    assert info["reward_contact"] == pytest.approx(-contact_cost)
    assert info["reward_ctrl"] == 0.0
    assert reward == pytest.approx(info["reward_forward"] - contact_cost + 1.0)
    action = np.full(16, 0.5)
    _, reward, *_ , info = env.step(action)
    assert info["reward_ctrl"] == pytest.approx(-(2 / 6) * 16 * 0.25)


def test_termination_on_flip():
    env = CentipedeEnv(6)
    env.reset(seed=0)
    qpos = env.data.qpos.copy()
    qpos[2] = 2.0  # torso far above the healthy range
    env.set_state(qpos, env.data.qvel.copy())
    *_, terminated, truncated, _ = env.step(np.zeros(16))
    assert terminated and not truncated


def test_registered_ids_and_time_limit():
    for n in CENTIPEDE_LEGS:
        assert gym.spec(f"gnnpolicy/Centipede-{n}-v0").max_episode_steps == 1000
    for n in CENTIPEDE_LEGS:
        assert gym.spec(f"gnnpolicy/CpCentipede-{n}-v0").kwargs["disabled_legs"] == (0, 1)
    env = gym.make("gnnpolicy/Centipede-v0", num_legs=7)
    assert env.unwrapped.model.nu == 2 * 7 + 6
    env = gym.make("gnnpolicy/Centipede-8-v0")
    assert env.unwrapped.model.nu == 22


@pytest.mark.parametrize("env_id", ["gnnpolicy/Centipede-6-v0", "gnnpolicy/CpCentipede-8-v0"])
def test_gymnasium_env_checker(env_id):
    from gymnasium.utils.env_checker import check_env

    check_env(gym.make(env_id).unwrapped, skip_render_check=True)


def test_deterministic_given_seed():
    a, b = CentipedeEnv(6), CentipedeEnv(6)
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    np.testing.assert_array_equal(oa, ob)
    act = np.linspace(-1, 1, 16)
    np.testing.assert_array_equal(a.step(act)[0], b.step(act)[0])


def test_batch_step_matches_single_step():
    envs = [CentipedeEnv(6) for _ in range(3)]
    twins = [CentipedeEnv(6) for _ in range(3)]
    for i, (e, t) in enumerate(zip(envs, twins)):
        e.reset(seed=i)
        t.reset(seed=i)
    actions = np.random.default_rng(0).uniform(-1, 1, (3, 16))
    obs, reward, terminated = CentipedeEnv.batch_step(envs, actions, lambda fn: [fn(0, 3)])
    for i, t in enumerate(twins):
        o, r, term, *_ = t.step(actions[i])
        np.testing.assert_allclose(obs[i], o)
        assert reward[i] == pytest.approx(r)
        assert terminated[i] == term
