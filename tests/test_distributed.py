"""The collectors for other machines: TorchRL's DistributedCollector (torch.distributed, worker
processes on this machine) and RayCollector (a local Ray instance), with the learner keeping the
observation statistics and sending them with the weights."""

import gnnpolicy

import importlib.util

import numpy as np

import pytest
import torch
from torchrl.collectors import Collector

from gnnpolicy.training.collectors import LearnerNormalization, NormalizedPolicy, WorkerEnv, make_collector
from gnnpolicy.modules import make_mlp_actor
from gnnpolicy.training import build_env, env_spec

from test_recipe import load_checkpoint, recipe, scalars, tiny


def short_episodes(env, steps=7):
    """The env's spec with episodes of ``steps`` steps: episodes start inside batches."""
    return {**env_spec(env), "max_episode_steps": steps}


def collect(env, policy=None, *, frames, batches, between=None):
    """``batches`` batches of one TorchRL ``Collector`` (``policy=None``: random actions),
    ``between()`` called after each."""
    collector = Collector(env, policy, frames_per_batch=frames, total_frames=frames * batches,
                          auto_register_policy_transforms=False)
    out = []
    for batch in collector:
        out.append(batch.clone())
        if between is not None:
            between()
    collector.shutdown()
    return out


def test_the_learner_counts_what_a_normaliser_in_one_process_counts():
    spec = short_episodes(gnnpolicy.make_env("gnnpolicy/Centipede-6-v0"))
    one_process = build_env(spec, num_envs=3, seed=5, num_threads=1)
    worker = WorkerEnv.remote(spec, 3, seed=5, num_threads=1)()
    learner = build_env(spec, num_envs=1, seed=0, num_threads=1).normalizer
    torch.manual_seed(0)
    local = collect(one_process, frames=60, batches=2)
    torch.manual_seed(0)
    remote = collect(worker, frames=60, batches=2)
    assert torch.equal(local[1]["action"], remote[1]["action"])  # the same robots and actions
    starts = remote[0]["episode_start"].squeeze(-1)
    assert starts[:, 0].all() and starts[:, 1:].any() and remote[1]["episode_start"].any()
    # an episode that starts after the last step is counted by the next batch (docs/scaling.md)
    assert not remote[1]["next", "done"][:, -1].any()
    post = LearnerNormalization(learner)
    for batch in remote:
        post(batch.unsqueeze(0))
    mine, theirs = learner.statistics(), one_process.normalizer.statistics()
    assert torch.equal(mine["count"], theirs["count"])
    torch.testing.assert_close(mine["mean"], theirs["mean"])
    torch.testing.assert_close(mine["m2"], theirs["m2"])


def test_the_learner_normalises_with_the_statistics_the_workers_acted_with():
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=3, seed=0)
    actor = make_mlp_actor(env)
    policy = NormalizedPolicy(actor, env.normalizer.clone())
    post = LearnerNormalization(env.normalizer)
    worker = WorkerEnv.remote(short_episodes(env), 3, seed=1, num_threads=1)()
    seen = []

    def learner_step():  # the learner's side of a batch, then TorchRL's hook on the worker
        raw = batches[-1]["node_obs"]
        acted_with = policy.normalizer.normalize(raw)
        seen.append((post(batches[-1].unsqueeze(0)), acted_with))
        policy.normalizer.mark_weight_update()

    batches = []
    collector = Collector(worker, policy, frames_per_batch=60, total_frames=180, auto_register_policy_transforms=False)
    for batch in collector:
        batches.append(batch.clone())
        learner_step()
    collector.shutdown()
    first, acted_with = seen[0]
    assert first.shape == (3, 20) and "episode_start" not in first.keys()
    torch.testing.assert_close(first["node_obs"], batches[0]["node_obs"].clamp(-5, 5))  # empty statistics
    for batch, acted_with in seen:
        torch.testing.assert_close(batch["node_obs"], acted_with, rtol=0, atol=0)
        with torch.no_grad():
            log_prob = actor.get_dist(batch.select(*actor.in_keys)).log_prob(batch["action"])
        torch.testing.assert_close(log_prob, batch["action_log_prob"], rtol=0, atol=1e-4)
    # the statistics moved between the batches, so a stale normaliser would have acted otherwise
    assert not torch.equal(seen[1][0]["node_obs"], env.normalizer.normalize(batches[1]["node_obs"]))
    with pytest.raises(ValueError, match=r"stacked batches \[K, num_envs / K, T\], got batch size \(3, 20\)"):
        post(batches[0])


def test_the_normalised_policy_sends_its_statistics_as_buffers_and_leaves_raw_features():
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2, seed=0)
    _ = env.rollout(3)
    policy = NormalizedPolicy(make_mlp_actor(env), env.normalizer.clone())
    weights = policy.state_dict()
    # TorchRL sends TensorDict.from_module(policy): the statistics go with the weights
    for name in ("count", "mean", "m2"):
        assert weights[f"normalizer.{name}"].data_ptr() == env.normalizer.statistics()[name].data_ptr()
    td = WorkerEnv.remote(env_spec(env), 2, seed=3, num_threads=1)().reset()
    raw = td["node_obs"].clone()
    policy(td)
    assert torch.equal(td["node_obs"], raw) and "action" in td.keys()


def check_two_worker_batches(backend, **options):
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=4, seed=0)
    actor = make_mlp_actor(env)
    torch.set_num_threads(2)
    assert torch.get_num_threads() == 2
    generators = torch.get_rng_state(), np.random.get_state()[1].copy()
    collector = make_collector(env, actor, frames_per_batch=32, total_frames=96, workers=2,
                               spec=short_episodes(env, 5), backend=backend, **options)
    # The workers' torch runs on one thread; the learner (where DistributedCollector builds and
    # seeds one worker env) keeps its own threads and random generators.
    assert torch.get_num_threads() == 2
    assert torch.equal(torch.get_rng_state(), generators[0]) and (np.random.get_state()[1] == generators[1]).all()
    frames, counted, new_episode = 0, 0, torch.ones(4, dtype=torch.bool)
    try:
        for batch in collector:
            assert batch.shape == (4, 8)
            frames += batch.numel()
            # The stored log-probabilities are those of the batch's normalised features: the workers
            # acted with the statistics (and weights) this process sent last.
            with torch.no_grad():
                log_prob = actor.get_dist(batch.select(*actor.in_keys)).log_prob(batch["action"])
            torch.testing.assert_close(log_prob, batch["action_log_prob"], rtol=0, atol=1e-4)
            # every step's observation and each episode's first, from the dones (episodes of 5 steps)
            done = batch["next", "done"].squeeze(-1)
            starts = torch.cat([new_episode[:, None], done[:, :-1]], 1)
            counted += batch.numel() + int(starts.sum())
            new_episode = done[:, -1]
            assert torch.equal(env.normalizer.count, torch.full_like(env.normalizer.count, counted))
            with torch.no_grad():  # a learning step's worth of change, for the workers to receive
                for parameter in actor.parameters():
                    parameter.add_(0.01)
            collector.update_policy_weights_()
    finally:
        collector.shutdown()
    assert frames == 96 and counted > 96 + 4  # episodes started inside the batches


@pytest.mark.timeout(240)
def test_a_distributed_collector_with_two_local_workers_acts_with_the_sent_statistics():
    check_two_worker_batches("distributed", launcher="mp")


@pytest.mark.timeout(240)
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="pip install ray (the ray extra)")
def test_a_ray_collector_with_two_workers_acts_with_the_sent_statistics():
    check_two_worker_batches("ray")


@pytest.mark.timeout(300)
def test_the_recipe_collects_with_two_distributed_workers_and_resumes(tmp_path):
    r = recipe()
    overrides = tiny(tmp_path, 256, "collector.backend=distributed", "collector.workers=2", "env.num_envs=4")
    summary = r.main(overrides)
    assert summary["frames"] == 256
    assert len(scalars(tmp_path, "train/loss_objective")) == 2
    checkpoint = load_checkpoint(tmp_path / "checkpoint.pt")
    assert checkpoint["normalizer"]["count"].min() >= 256 + 4  # both workers' robots, steps and resets
    assert checkpoint["env_state"] is None and checkpoint["collector_state"] is None  # not exact (docs)
    summary = r.main([f"resume={tmp_path}", "collector.total_frames=384", "optim.lr=0.0001"])
    assert summary["frames"] == 384
    assert [f for f, _ in scalars(tmp_path, "train/loss_objective")] == [128, 256, 384]
    resumed = load_checkpoint(tmp_path / "checkpoint.pt")
    assert resumed["normalizer"]["count"].min() >= checkpoint["normalizer"]["count"].max() + 128


def test_bad_backends_are_refused_where_they_meet(tmp_path):
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2, seed=0)
    actor = make_mlp_actor(env)
    with pytest.raises(ValueError, match=r"unknown collector backend 'dask'; allowed: \('local', 'distributed', 'ray'\)"):
        make_collector(env, actor, frames_per_batch=8, total_frames=8, backend="dask")
    with pytest.raises(ValueError, match=r"unknown launcher 'slurm' for backend='distributed'; allowed: \('mp', 'submitit'\)"):
        make_collector(env, actor, frames_per_batch=8, total_frames=8, backend="distributed", launcher="slurm",
                       spec=env_spec(env))
    with pytest.raises(ValueError, match="backend='ray' sends the policy to its workers as it is: it needs device='cpu'"):
        make_collector(env, actor, frames_per_batch=8, total_frames=8, backend="ray", device="cuda",
                       spec=env_spec(env))
    with pytest.raises(ValueError, match="collector.backend='dask'; allowed: local, distributed, ray"):
        recipe().main(tiny(tmp_path, 128, "collector.backend=dask"))
    with pytest.raises(ValueError, match=r"collector.backend=ray with several robots \(env.legs=\[4, 6\]\) needs env.normalize=none"):
        recipe().main(tiny(tmp_path, 128, "collector.backend=ray", "env.legs=[4,6]", "env.normalize=node_type"))
    mixed = gnnpolicy.make_mixed_env("gnnpolicy/Centipede-v0", [{"num_legs": 4}, {"num_legs": 6}], 2, normalize="node_type")
    with pytest.raises(ValueError, match="normalises on the learner with one robot's normaliser; this env's is a SharedNormalizer"):
        make_collector(mixed, actor, frames_per_batch=8, total_frames=8, backend="distributed", spec=env_spec(mixed))
