"""The batched TorchRL env, graph observations, normalisation and bad input."""

import threading
import time

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

import gnnpolicy
from gnnpolicy.envs import CentipedeEnv
from gnnpolicy.transforms import GraphObservationNorm


@pytest.mark.parametrize(
    "env_id,normalize",
    [("gnnpolicy/Centipede-6-v0", "element"), ("gnnpolicy/CpCentipede-6-v0", "node_type"),
     ("Ant-v5", None), ("HalfCheetah-v5", "element"), ("Hopper-v5", "node_type")],
)
def test_check_env_specs(env_id, normalize):
    env = gnnpolicy.make_env(env_id, num_envs=3, normalize=normalize, seed=0)
    check_env_specs(env)
    td = env.rollout(4)
    n, f = env.obs_map.index.shape
    assert td["next", "node_obs"].shape == (3, 4, n, f)
    assert td["next", "node_type"].dtype == torch.int64
    assert td["action"].shape == (3, 4, env.graph.num_actions)
    env.close()


def test_node_obs_values_match_hand_picked_entries():
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2, normalize=None, seed=0)
    td = env.reset()
    obs, node_obs = td["observation"], td["node_obs"]
    names = env.graph.node_names
    # root row starts with qpos[2] (z), the quaternion, then the free joint's qvel
    assert torch.equal(node_obs[:, 0, :5], obs[:, :5])
    assert torch.equal(node_obs[:, 0, 5:11], obs[:, 21:27])
    ankle = names.index("ankle_4")
    model = env.model
    assert torch.equal(node_obs[:, ankle, 0], obs[:, model.joint("ankle_4").qposadr[0] - 2])
    assert torch.equal(node_obs[:, ankle, 1], obs[:, 21 + model.joint("ankle_4").dofadr[0]])
    assert (node_obs[:, ankle, 8:] == 0).all()
    assert td["node_actuated"][0].tolist() == [False] + [True] * 16
    assert td["node_type"][0, names.index("bodyupdown_2")] == 5


def test_batched_env_matches_gymnasium_env():
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2, normalize=None, num_threads=2)
    env.set_seed(5)
    td = env.reset()
    twin = CentipedeEnv(6)
    obs, _ = twin.reset(seed=6)  # the second copy is seeded with seed + 1
    np.testing.assert_allclose(td["observation"][1].numpy(), obs, rtol=1e-6, atol=1e-6)
    action = torch.linspace(-1, 1, 16).expand(2, -1)
    out = env.step(td.set("action", action))
    obs, reward, *_ = twin.step(action[1].numpy())
    np.testing.assert_allclose(out["next", "observation"][1].numpy(), obs, rtol=1e-5, atol=1e-5)
    assert out["next", "reward"][1].item() == pytest.approx(reward, rel=1e-5)


def test_time_limit_is_a_truncation_and_partial_reset():
    env = gnnpolicy.make_env("HalfCheetah-v5", num_envs=2, normalize=None, max_episode_steps=5, seed=0)
    td = env.rollout(7, break_when_any_done=False)
    truncated, terminated = td["next", "truncated"][..., 0], td["next", "terminated"][..., 0]
    assert truncated[:, 4].all() and not truncated[:, :4].any()
    assert not terminated.any()
    assert td["next", "done"][:, 4].all()
    assert not td["next", "done"][:, 5].any()  # reset after the limit, a new episode runs


def test_threads_give_the_same_result_as_one_thread():
    outs = []
    action = torch.rand(4, 16) * 2 - 1
    for threads in (1, 2):
        env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=4, normalize=None, num_threads=threads)
        env.set_seed(0)
        td = env.reset()
        outs.append(env.step(td.set("action", action))["next", "observation"])
    torch.testing.assert_close(outs[0], outs[1])


def test_threads_take_the_envs_as_they_come_free():
    """A thread that cannot start (here: held until the others are done) leaves its envs to the
    calling thread, and every env is stepped once, the results in the envs' order."""
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=6, normalize=None, num_threads=2)
    caller, calls, others_done = threading.get_ident(), [], threading.Event()

    def fn(start, stop):
        if threading.get_ident() != caller:
            assert others_done.wait(timeout=10), "the calling thread did not take the held thread's envs"
        calls.append((threading.get_ident(), start, stop))
        if sum(ident == caller for ident, _, _ in calls) >= 5:
            others_done.set()
        return list(range(start, stop))

    results = env.run_chunks(fn)
    env.close()
    assert [i for chunk in results for i in chunk] == list(range(6))
    assert sorted(start for _, start, _ in calls) == list(range(6))
    assert sum(ident == caller for ident, _, _ in calls) >= 5


@pytest.mark.parametrize("raiser", ["calling thread", "pool thread"])
def test_an_error_on_a_thread_stops_the_others_and_reaches_the_caller_when_all_have_stopped(raiser):
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=8, normalize=None, num_threads=3)
    caller, finished, raised = threading.get_ident(), [], threading.Event()

    def fn(start, stop):
        if (threading.get_ident() == caller) == (raiser == "calling thread") and not raised.is_set():
            raised.set()
            raise ValueError(f"env {start} failed")
        time.sleep(0.05)
        finished.append(time.monotonic())
        return [start]

    try:
        with pytest.raises(ValueError, match="failed"):
            env.run_chunks(fn)
        raised_at = time.monotonic()
        time.sleep(0.2)
    finally:
        env.close()
    assert all(t <= raised_at for t in finished)  # no thread was still stepping when it raised
    assert len(finished) < 7  # the threads took no more envs after the error


def test_a_thread_that_is_not_free_is_not_waited_for_when_nothing_is_left():
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=4, normalize=None, num_threads=2)
    release = threading.Event()
    try:
        env._pool.submit(release.wait, 10)  # the pool's one thread, busy elsewhere
        start = time.monotonic()
        results = env.run_chunks(lambda a, b: [a])
        took = time.monotonic() - start
        release.set()
        assert results == [[i] for i in range(4)]
        assert took < 5
    finally:
        release.set()
        env.close()


def _norm_pair(mode):
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=4, normalize=None, seed=0)
    raw = env.rollout(50, break_when_any_done=False)["next", "node_obs"]
    return env, raw, GraphObservationNorm(env.obs_map, mode)


def test_element_normalisation_matches_batch_statistics():
    env, raw, norm = _norm_pair("element")
    for chunk in raw.unbind(1):  # many small updates == one big batch
        norm.update(chunk)
    flat = raw.reshape(-1, *raw.shape[-2:]).double()
    torch.testing.assert_close(norm.mean, flat.mean(0).expand_as(norm.mean))
    torch.testing.assert_close(norm.var, flat.var(0, unbiased=False), rtol=1e-6, atol=1e-9)
    out = norm.normalize(raw[:, 0])
    expected = ((raw[:, 0] - norm.mean.float()) / (norm.var.float() + norm.eps).sqrt()).clamp(-5, 5)
    torch.testing.assert_close(out, expected * env.obs_map.mask)
    assert (out[..., ~env.obs_map.mask] == 0).all()


def test_node_type_normalisation_shares_statistics():
    env, raw, norm = _norm_pair("node_type")
    norm.update(raw)
    graph = env.graph
    hips = [i for i, t in enumerate(graph.node_type_names) if t == "lefthip"]
    pooled = raw[..., hips, :8].reshape(-1, 8).double()
    row = graph.type_vocabulary.index("lefthip")
    torch.testing.assert_close(norm.mean[row, :8], pooled.mean(0))
    torch.testing.assert_close(norm.var[row, :8], pooled.var(0, unbiased=False), rtol=1e-6, atol=1e-9)
    assert norm.mean.shape == (6, 17)


def test_normaliser_state_dict_round_trip_and_freeze():
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2, normalize="element", seed=0)
    env.rollout(10)
    norm = env.normalizer
    assert norm.count[0, 0] == 2 * 11  # reset + 10 steps, each env counted once
    fresh = GraphObservationNorm(env.obs_map, "element")
    fresh.load_state_dict(norm.state_dict())
    torch.testing.assert_close(fresh.mean, norm.mean)
    norm.freeze()
    before = norm.mean.clone()
    env.rollout(5)
    torch.testing.assert_close(norm.mean, before)


def test_partial_reset_counts_only_reset_envs():
    env = gnnpolicy.make_env("HalfCheetah-v5", num_envs=3, normalize="element", max_episode_steps=4, seed=0)
    env.rollout(6, break_when_any_done=False)
    # 1 reset + 6 steps per env + 1 auto-reset each after step 4, all for every env
    assert env.normalizer.count[0, 0] == 3 * (1 + 6 + 1)


def test_normaliser_transfer_to_a_larger_robot():
    env6, raw, norm = _norm_pair("element")
    norm.update(raw)
    g8 = gnnpolicy.make_env("gnnpolicy/Centipede-8-v0", num_envs=1, normalize=None).obs_map
    moved = norm.transfer_to(g8)
    names6, names8 = env6.graph.node_names, g8.graph.node_names
    same = names8.index("ankle_3")
    for stat in ("mean", "var", "count"):  # a node both robots have: its own statistics
        torch.testing.assert_close(getattr(moved, stat)[same], getattr(norm, stat)[names6.index("ankle_3")])
    new = names8.index("lefthip_6")  # Centipede-6 has no leg 6: the lefthip average
    hips = [i for i, t in enumerate(env6.graph.node_type_names) if t == "lefthip"]
    for stat in ("mean", "var", "count"):
        torch.testing.assert_close(getattr(moved, stat)[new], getattr(norm, stat)[hips].mean(0))
    assert not torch.equal(moved.mean[new], moved.mean[names8.index("lefthip_0")])  # the average, not a copy
    # transfer_policy puts the same statistics into the target env's normaliser, frozen
    env8 = gnnpolicy.make_env("gnnpolicy/Centipede-8-v0", num_envs=1, normalize="element")
    gnnpolicy.transfer_policy(gnnpolicy.make_ggnn_actor(env6, num_steps=1), env8, normalizer=norm)
    for stat in ("mean", "var", "count"):
        torch.testing.assert_close(getattr(env8.normalizer, stat), getattr(moved, stat))
    assert env8.normalizer.frozen
    by_type = GraphObservationNorm(env6.obs_map, "node_type")
    by_type.update(raw)
    torch.testing.assert_close(by_type.transfer_to(g8).mean, by_type.mean)


def test_bad_input_errors():
    with pytest.raises(ValueError, match="num_legs must be an integer >= 4, got 3"):
        CentipedeEnv(3)
    with pytest.raises(ValueError, match="num_legs must be an integer >= 4, got 4.5"):
        CentipedeEnv(4.5)
    with pytest.raises(ValueError, match="cannot disable leg 6: a Centipede-6 has legs 0..5"):
        CentipedeEnv(6, disabled_legs=(6,))
    with pytest.raises(ValueError, match="unknown env id 'gnnpolicy/Centipod-6-v0'"):
        gnnpolicy.make_env("gnnpolicy/Centipod-6-v0")
    with pytest.raises(ValueError, match="normalize='batch'; allowed: element, node_type or None"):
        gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", normalize="batch")
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=0)
    from gnnpolicy.graph import Segment

    with pytest.raises(ValueError, match="observations have 139 values but the layout describes 141"):
        gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", layout=(Segment("qpos"), Segment("qvel"), Segment("cfrc_ext")))


def test_actions_are_clipped_to_the_bounds():
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2, normalize=None, num_threads=1)
    env.set_seed(0)
    td = env.reset()
    big = torch.full((2, 16), 3.0)
    out = env.step(td.clone().set("action", big))
    twin = CentipedeEnv(6)
    twin.reset(seed=0)
    _, reward, *_ = twin.step(np.ones(16))
    assert out["next", "reward"][0].item() == pytest.approx(reward, rel=1e-5)
    assert torch.equal(out["action"], big)  # the sample itself is kept


def test_shared_statistics_are_one_set_across_pickles_and_save_as_plain_tensors(tmp_path):
    import pickle

    import cloudpickle

    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2)
    other = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=3)
    shared = env.normalizer.share_statistics(tmp_path)
    # TorchRL sends env factories to its workers with cloudpickle: the statistics must stay one set.
    other.normalizer.use_statistics(pickle.loads(cloudpickle.dumps(shared)))
    before = env.normalizer.count.clone()
    other.rollout(4)
    assert torch.equal(env.normalizer.count, before + 3 * 5)  # 3 robots: a reset and 4 steps each
    state = env.normalizer.state_dict()
    assert all(type(state[k]) is torch.Tensor for k in ("count", "mean", "m2"))
    torch.save(state, tmp_path / "stats.pt")
    loaded = torch.load(tmp_path / "stats.pt", weights_only=True)
    torch.testing.assert_close(loaded["mean"], env.normalizer.mean.as_subclass(torch.Tensor))
    eight = gnnpolicy.make_env("gnnpolicy/Centipede-8-v0", num_envs=1)
    with pytest.raises(ValueError, match=r"statistics 'count' of shape \(17, 1\).*do not fit this normaliser's \(23, 1\)"):
        eight.normalizer.use_statistics(shared)
    for e in (env, other, eight):
        e.close()


def test_a_non_finite_action_is_refused_naming_the_env():
    """MuJoCo would reset the physics on a NaN command and the robot would jump to its start."""
    env = gnnpolicy.make_env("gnnpolicy/Centipede-4-v0", num_envs=2, seed=0)
    td = env.reset()
    td["action"] = torch.zeros(2, 10)
    td["action"][1, 3] = float("nan")
    with pytest.raises(ValueError, match=r"the action of env\(s\) \[1\] has non-finite entries"):
        env.step(td)
    td["action"][1, 3] = 0.0
    assert torch.isfinite(env.step(td)["next", "reward"]).all()
    env.close()


def test_the_thread_pool_follows_the_cpu_affinity(monkeypatch):
    from gnnpolicy.envs import batched

    monkeypatch.setattr(batched.os, "sched_getaffinity", lambda pid: {0}, raising=False)
    env = gnnpolicy.make_env("gnnpolicy/Centipede-4-v0", num_envs=8, seed=0)
    assert env.base_env.num_threads == 1  # one usable core, however many the machine has
    env.close()
