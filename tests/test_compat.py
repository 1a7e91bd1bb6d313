"""Each private attribute of torch and TorchRL that gnnpolicy reaches (gnnpolicy/compat.py),
pinned against the installed versions: an upgrade that moves one fails here, by name."""

import signal

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.objectives import ClipPPOLoss, TD3Loss
from torchrl.trainers import Trainer

import gnnpolicy
from gnnpolicy import compat
from gnnpolicy.modules import make_mlp_actor, make_mlp_critic, make_td3_actor_critic
from gnnpolicy.training import env_spec
from gnnpolicy.training.collectors import make_collector
from gnnpolicy.training.run import dead_workers


@pytest.fixture(scope="module")
def env():
    env = gnnpolicy.make_env("gnnpolicy/Centipede-4-v0", num_envs=2, seed=0)
    yield env
    env.close()


def trainer_of(env, frames=8):
    actor, critic = make_mlp_actor(env), make_mlp_critic(env)
    collector = Collector(env, actor, frames_per_batch=4, total_frames=frames)
    loss = ClipPPOLoss(actor, critic)
    optimizer = torch.optim.Adam(loss.parameters())
    return Trainer(collector=collector, total_frames=frames, frame_skip=1, loss_module=loss, optimizer=optimizer,
                   optim_steps_per_batch=1, log_interval=0), collector


def test_the_stop_reason_is_none_until_a_signal_stops_the_trainer(env):
    trainer, collector = trainer_of(env, frames=400)
    assert compat.trainer_stop_reason(trainer) is None
    fired = []

    def stop(batch):
        if not fired:
            fired.append(1)
            signal.raise_signal(signal.SIGINT)

    trainer.register_op("batch_process", stop)
    with trainer.stop_on_signal():
        trainer.train()
    assert compat.trainer_stop_reason(trainer) is not None and "SIGINT" in str(compat.trainer_stop_reason(trainer))
    assert trainer.collected_frames < 400


def test_the_collectors_carrier_is_the_tensordict_it_steps_from(env):
    collector = Collector(env, make_mlp_actor(env), frames_per_batch=4, total_frames=8)
    next(iter(collector))
    carrier = compat.collector_carrier(collector)
    assert carrier.batch_size == env.batch_size and "node_obs" in carrier.keys()
    collector.shutdown()


def test_td3_losss_detached_critics_and_weakref_cleanup(env):
    actor, qvalue = make_td3_actor_critic("mlp", env, hidden_sizes=(8,))
    loss = TD3Loss(actor, qvalue, action_spec=env.action_spec_unbatched, num_qvalue_nets=2)
    params = compat.detached_qvalue_params(loss)
    assert params.batch_size[0] == 2 and not any(p.requires_grad for p in params.values(True, True))
    compat.clear_loss_weakrefs(loss, TensorDict({}, []), "actor_network_params")


def test_vmapped_tensors_are_told_apart():
    assert not compat.is_vmapped(torch.ones(3))
    seen = []
    torch.vmap(lambda x: seen.append(compat.is_vmapped(x)) or x)(torch.ones(2, 3))
    assert seen == [True]


def test_a_losss_mask_keys_and_inductors_switches(env):
    loss = ClipPPOLoss(make_mlp_actor(env), make_mlp_critic(env))
    assert callable(getattr(loss, "_loss_mask_keys", None)), "TorchRL's losses no longer name their mask keys there"
    assert isinstance(compat.loss_mask_keys(loss), tuple)
    assert compat.loss_mask_keys(object()) == ()
    assert hasattr(compat.inductor_config(), "deterministic")


def test_a_missing_attribute_names_itself_and_the_versions():
    with pytest.raises(compat.IncompatibleVersion, match=r"has no '_stop_training' .*TorchRL 0\.15.*gnnpolicy/compat\.py"):
        compat.trainer_stop_reason(object())


def test_the_normaliser_keeps_its_statistics_through_nn_module_apply():
    """``GraphObservationNorm`` overrides ``nn.Module._apply`` (its one private torch use outside
    gnnpolicy.compat): every move and cast of a module must still go through it."""
    import inspect

    import gnnpolicy
    from gnnpolicy.transforms import GraphObservationNorm

    assert list(inspect.signature(torch.nn.Module._apply).parameters)[:3] == ["self", "fn", "recurse"], (
        "torch.nn.Module._apply changed: gnnpolicy.transforms.normalization.GraphObservationNorm._apply must follow")
    env = gnnpolicy.make_env("gnnpolicy/Centipede-4-v0", num_envs=1)
    norm = next(t for t in env.transform if isinstance(t, GraphObservationNorm))
    norm.float()
    state = norm.state_dict()
    assert all(state[name].dtype == torch.float64 and state[name].device.type == "cpu" for name in ("count", "mean", "m2"))
    env.close()



def test_a_multiprocess_collectors_workers_are_its_procs_and_a_dead_one_is_named():
    # TorchRL's collectors keep their worker processes in the public but undocumented ``procs``:
    # ``dead_workers`` reads it, and without it the check before each weight send would see nothing.
    env = gnnpolicy.make_env("gnnpolicy/Centipede-4-v0", num_envs=4, seed=0)
    collector = make_collector(env, make_mlp_actor(env), frames_per_batch=32, total_frames=64, workers=2,
                               spec=env_spec(env))
    try:
        next(iter(collector))
        assert len(collector.procs) == 2 and dead_workers(collector) == []
        collector.procs[1].kill()
        collector.procs[1].join(30)
        assert dead_workers(collector) == ["1 (exit code -9)"]
    finally:
        collector.shutdown()
        env.close()
    assert dead_workers(Collector(env, make_mlp_actor(env), frames_per_batch=4, total_frames=8)) == []
