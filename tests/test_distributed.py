"""The collectors for other machines: TorchRL's DistributedCollector (torch.distributed, worker
processes on this machine) and RayCollector (a local Ray instance), with the learner keeping the
observation statistics and sending them with the weights."""

import gnnpolicy

import importlib.util

import pytest
import torch
from torchrl.collectors import Collector

from gnnpolicy.collectors import LearnerNormalization, NormalizedPolicy, WorkerEnv, make_collector
from gnnpolicy.modules import make_mlp_actor
from gnnpolicy.runs import env_spec

from test_recipe import load_checkpoint, recipe, scalars, tiny


def raw_rollout(env, policy, frames, seed=1):
    """A batch of a remote worker's env (raw features, episode starts marked), stacked as a
    distributed collector stacks one worker's batch: ``[1, n, T]``."""
    worker_env = WorkerEnv.remote(env_spec(env), env.batch_size[0], seed, num_threads=1)()
    collector = Collector(worker_env, policy, frames_per_batch=frames, total_frames=frames,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    return batch.unsqueeze(0)


def test_the_learner_normalises_with_the_statistics_the_workers_used_then_counts_what_one_process_would():
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=3, seed=0)
    actor = make_mlp_actor(env)
    policy = NormalizedPolicy(actor, env.normalizer.clone())
    norm, post = env.normalizer, LearnerNormalization(env.normalizer)
    first = raw_rollout(env, policy, 60)
    raw, raw_next = first["node_obs"][0].clone(), first["next", "node_obs"][0].clone()
    starts = first["episode_start"][0].squeeze(-1)
    assert starts[:, 0].all()
    batch = post(first)
    assert batch.shape == (3, 20) and "episode_start" not in batch.keys()
    torch.testing.assert_close(batch["node_obs"], raw.clamp(-5, 5))  # empty statistics: the features as they came
    # counted: every step's observation and the episodes' first ones, as a normaliser in one process counts them
    counted = torch.cat([raw[starts], raw_next.reshape(-1, *raw.shape[-2:])]).double()
    assert torch.equal(norm.count, torch.full((17, 1), float(len(counted)), dtype=torch.float64))
    torch.testing.assert_close(norm.mean, counted.mean(0))
    torch.testing.assert_close(norm.var, counted.var(0, correction=0))

    # The next batch: acted on with these statistics, normalised with them, then merged.
    policy.normalizer.mark_weight_update()  # what TorchRL's weight update does on a worker
    second = raw_rollout(env, policy, 60, seed=2)
    raw = second["node_obs"][0].clone()
    acted = policy.normalizer.normalize(raw)
    batch = post(second)
    torch.testing.assert_close(batch["node_obs"], acted, rtol=0, atol=0)
    log_prob = actor.get_dist(batch.select(*actor.in_keys)).log_prob(batch["action"])
    torch.testing.assert_close(log_prob, batch["action_log_prob"], rtol=0, atol=1e-4)
    new_starts = second["episode_start"][0].sum().item()
    assert torch.equal(norm.count, torch.full((17, 1), len(counted) + 60.0 + new_starts, dtype=torch.float64))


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
    threads = torch.get_num_threads()
    collector = make_collector(env, actor, frames_per_batch=32, total_frames=96, workers=2, spec=env_spec(env),
                               backend=backend, **options)
    # The workers' torch runs on one thread; the learner (which builds one worker env) keeps its own.
    assert torch.get_num_threads() == threads
    counts, frames = [], 0
    try:
        for batch in collector:
            assert batch.shape == (4, 8)
            frames += batch.numel()
            # The stored log-probabilities are those of the batch's normalised features: the workers
            # acted with the statistics (and weights) this process sent last.
            with torch.no_grad():
                log_prob = actor.get_dist(batch.select(*actor.in_keys)).log_prob(batch["action"])
            torch.testing.assert_close(log_prob, batch["action_log_prob"], rtol=0, atol=1e-4)
            counts.append(env.normalizer.count.min().item())
            with torch.no_grad():  # a learning step's worth of change, for the workers to receive
                for parameter in actor.parameters():
                    parameter.add_(0.01)
            collector.update_policy_weights_()
    finally:
        collector.shutdown()
    assert frames == 96
    # 4 first observations, then every step and any episode start; later batches saw new statistics
    assert counts[0] >= 36 and counts[1] >= counts[0] + 32 and counts[2] >= counts[1] + 32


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
