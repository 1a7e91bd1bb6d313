"""Collectors over gnnpolicy envs: one process; K worker processes on this machine with TorchRL's
own ``MultiSyncCollector``, all of them updating one set of observation statistics; or K workers
on any machines with TorchRL's distributed collectors (``DistributedCollector`` over
torch.distributed, ``RayCollector`` over Ray), whose statistics the learner keeps and sends with
the weights (``docs/scaling.md``)."""

from __future__ import annotations

import atexit
import contextlib
import functools
import multiprocessing
import os
import shutil
import signal
import socket
import tempfile
import threading
import weakref
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import InitTracker, Transform
from torchrl.weight_update import SharedMemWeightSyncScheme

from gnnpolicy.factories.graph_env import GraphEnv
from gnnpolicy.training import build_env
from gnnpolicy.training.seeds import worker_seed
from gnnpolicy.transforms import GraphObservationNorm

__all__ = ["BACKENDS", "LAUNCHERS", "LearnerNormalization", "NormalizedPolicy", "WorkerEnv", "make_collector"]

BACKENDS = ("local", "distributed", "ray")
LAUNCHERS = ("mp", "submitit")
EPISODE_START = "episode_start"  # the remote workers' InitTracker key: which root observations start an episode


class WorkerEnv:
    """A picklable env factory for a collector worker: :func:`~gnnpolicy.training.build_env` of
    ``spec`` with ``num_envs`` copies, its normaliser reading and updating ``statistics`` (the
    memory-mapped tensors of the main process's normaliser, ``share_statistics``), then ``append`` transforms (classes or
    other picklable callables returning a transform), its physics on ``num_threads`` threads
    (default: the cores the process may use) and torch on ``torch_threads`` (default: torch's
    own). The worker's torch and numpy generators are seeded with ``seed`` too (its action
    sampling)."""

    def __init__(self, spec: dict, num_envs: int, seed: int, *, statistics: dict | None = None, lock=None,
                 append: Sequence[Callable[[], Transform]] = (), num_threads: int | None = None,
                 torch_threads: int | None = None):
        self.spec, self.num_envs, self.seed = spec, num_envs, seed
        self.statistics, self.lock, self.append, self.num_threads = statistics, lock, tuple(append), num_threads
        self.torch_threads = torch_threads

    @classmethod
    def remote(cls, spec: dict, num_envs: int, seed: int, *, append: Sequence[Callable[[], Transform]] = (),
               num_threads: int | None = None) -> WorkerEnv:
        """The factory for a worker of a distributed collector, on any machine: its env emits raw
        node features (no normaliser; the policy normalises, :class:`NormalizedPolicy`) and marks
        the observations that start an episode (TorchRL's ``InitTracker``, key ``"episode_start"``),
        which :class:`LearnerNormalization` counts into the statistics. The worker's torch runs
        on one thread, as TorchRL gives its ``MultiSyncCollector`` workers: with torch's default
        (a thread per core) in each, the workers and the learner take turns for the same cores."""
        return cls({**spec, "normalize": None}, num_envs, seed, num_threads=num_threads, torch_threads=1,
                   append=(*append, functools.partial(InitTracker, init_key=EPISODE_START)))

    def __call__(self) -> GraphEnv:
        if self.torch_threads is not None:
            torch.set_num_threads(self.torch_threads)
        torch.manual_seed(self.seed)
        np.random.seed(self.seed % 2**32)
        # default: the cores this process may run on (a SLURM job's share of its node), not the node's
        num_threads = self.num_threads or len(os.sched_getaffinity(0))
        env = build_env(self.spec, num_envs=self.num_envs, seed=self.seed, num_threads=num_threads)
        if self.statistics is not None:
            env.normalizer.use_statistics(self.statistics, self.lock)
        for make_transform in self.append:
            env.append_transform(make_transform())
        return env


class NormalizedPolicy(TensorDictModuleBase):
    """``policy`` acting on node features z-scored by ``normalizer`` (a normaliser outside any
    env, :meth:`GraphObservationNorm.clone`), leaving the raw features in the tensordict.

    The collection policy of a distributed collector's workers: the statistics are the
    normaliser's buffers, so TorchRL's ``update_policy_weights_()`` sends them with the weights
    (``TensorDict.from_module`` holds buffers), and ``mark_weight_update`` clears the
    normaliser's cache on the worker. Reads ``policy.in_keys``, writes what ``policy`` writes.
    """

    def __init__(self, policy: TensorDictModuleBase, normalizer: GraphObservationNorm):
        super().__init__()
        self.policy, self.normalizer = policy, normalizer
        self.in_keys, self.out_keys = list(policy.in_keys), list(policy.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        key = self.normalizer.in_keys[0]
        normalized = self.normalizer(tensordict.copy())  # forward(): normalises, never updates
        return tensordict.update(self.policy(normalized).exclude(key))


class LearnerNormalization:
    """The learner's side of :class:`NormalizedPolicy` (a distributed collector's ``postproc``):
    the workers' stacked batches ``[K, n, T]`` as one ``[K * n, T]`` batch (worker-major, like
    ``MultiSyncCollector(cat_results=0)``), its raw node features (root and ``next``) z-scored
    by ``normalizer`` with the statistics the workers acted with, then merged into them: every
    ``next`` observation and the root observations that start an episode, the observations a
    normaliser in one process counts. The new statistics reach the workers with the next
    ``update_policy_weights_()``, so each batch is normalised with the statistics of the
    batches before it (one batch behind a normaliser in one process, whose statistics move at
    every step). ``normalizer=None``: the flattening alone."""

    def __init__(self, normalizer: GraphObservationNorm | None):
        self.normalizer = normalizer

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if batch.ndim != 3:
            raise ValueError(f"LearnerNormalization takes the workers' stacked batches [K, num_envs / K, T], got batch "
                             f"size {tuple(batch.batch_size)}")
        batch = torch.cat(list(batch.unbind(0)), 0)
        norm = self.normalizer
        starts = batch.get(EPISODE_START, None)
        batch = batch.exclude(EPISODE_START, ("next", EPISODE_START))
        if norm is None:
            return batch
        key = norm.in_keys[0]
        raw, raw_next = batch.get(key), batch.get(("next", key))
        batch.set(key, norm.normalize(raw))
        batch.set(("next", key), norm.normalize(raw_next))
        if not norm.frozen:
            if starts is None:
                raise ValueError(f"the batch lacks {EPISODE_START!r}, which marks the observations that start an "
                                 "episode: build the workers' envs with WorkerEnv.remote")
            norm.update(torch.cat([raw[starts.reshape(raw.shape[:-2])], raw_next.reshape(-1, *raw_next.shape[-2:])]))
        return batch


def make_collector(env: GraphEnv, policy, *, frames_per_batch: int, total_frames: int, workers: int = 1,
                   seed: int = 0, spec: dict | None = None, append: Sequence[Callable[[], Transform]] = (),
                   device: torch.device | str = "cpu", init_random_frames: int = 0, backend: str = "local",
                   launcher: str = "mp", ray_address: str | None = None, slurm_kwargs: dict | None = None):
    """A TorchRL collector of ``policy`` on ``env``'s robots; batches are ``[num_envs, T]``.

    ``workers=1``: TorchRL's ``Collector`` steps ``env`` in this process. ``workers=K``:
    ``MultiSyncCollector`` runs K processes, each stepping ``env.batch_size[0] / K`` robots of
    its own (built from ``spec``, seeded ``seeds.worker_seed(seed, k)``, with the ``append``
    transforms that ``env`` has too), and concatenates their batches along the env dimension;
    ``env`` itself is not stepped, but its normaliser's statistics move into memory-mapped files
    (``GraphObservationNorm.share_statistics``, under ``/dev/shm``) and every worker's
    normaliser updates them under one lock, so evaluation and checkpoints read ``env.normalizer``
    as with one process. Weights reach the workers with TorchRL's own
    ``collector.update_policy_weights_()``. ``init_random_frames``: the first frames act with
    random actions from the action spec (TorchRL's, for off-policy runs).

    ``backend="distributed"`` (TorchRL's ``DistributedCollector``, torch.distributed's gloo) or
    ``"ray"`` (TorchRL's ``RayCollector``; ``pip install ray``): K workers (K=1 too), on this
    machine or others, each a ``Collector`` over ``env.batch_size[0] / K`` robots of its own
    (:meth:`WorkerEnv.remote`, seeded as above), gathered in step (``sync=True``: every batch
    acted with the weights of the last ``update_policy_weights_()``). The workers act through
    :class:`NormalizedPolicy` and this process keeps ``env.normalizer``'s statistics
    (:class:`LearnerNormalization`), so batches come out as with ``"local"``, normalised.
    ``launcher``: ``"mp"`` starts the distributed workers as processes here; ``"submitit"``
    as SLURM jobs (``pip install submitit``; ``slurm_kwargs`` over TorchRL's
    ``DEFAULT_SLURM_CONF``, whose ``timeout_min`` is 10). ``ray_address``: ``None`` starts Ray here,
    ``"auto"`` (or an address) joins a cluster started with ``ray start``. Remote backends
    need a CPU learner (``device="cpu"``).
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown collector backend {backend!r}; allowed: {BACKENDS}")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    common = dict(frames_per_batch=frames_per_batch, total_frames=total_frames, policy_device=device,
                  storing_device=device, env_device="cpu")
    # the GGNN's GRU runs within a step: no recurrent state for TorchRL to register
    worker_collector_kwargs = dict(auto_register_policy_transforms=False)
    if backend == "local" and workers == 1:
        return Collector(env, policy, init_random_frames=init_random_frames or None, **common,
                         **worker_collector_kwargs)
    num_envs = env.batch_size[0]
    if num_envs % workers or frames_per_batch % num_envs:
        raise ValueError(
            f"{workers} workers need env.num_envs ({num_envs}) to be a multiple of the workers and frames per "
            f"batch ({frames_per_batch}) a multiple of env.num_envs"
        )
    if spec is None:
        raise ValueError(f"backend={backend!r} with {workers} workers needs the env's spec (gnnpolicy.training.env_spec) "
                         "to build the workers' envs")
    if backend != "local":  # SIGINT only: TorchRL's shutdown of remote workers has no kill to fall back on
        with _started_ignoring_stop_signals(signal.SIGINT):
            return _remote_collector(env, policy, backend=backend, launcher=launcher, ray_address=ray_address,
                                     slurm_kwargs=slurm_kwargs, workers=workers, seed=seed, spec=spec, append=append,
                                     device=device, init_random_frames=init_random_frames, common=common,
                                     worker_collector_kwargs=worker_collector_kwargs)
    common |= dict(init_random_frames=init_random_frames or None, **worker_collector_kwargs)
    statistics, lock, directory = None, None, None
    if env.normalizer is not None:
        shm = Path("/dev/shm")
        directory = tempfile.mkdtemp(prefix="gnnpolicy-stats-", dir=shm if shm.is_dir() else None)
        statistics = env.normalizer.share_statistics(directory)
        lock = multiprocessing.get_context("spawn").Lock()
    factories = [WorkerEnv(spec, num_envs // workers, worker_seed(seed, k), statistics=statistics, lock=lock,
                           append=append, num_threads=_cores_per_worker(workers)) for k in range(workers)]
    with _started_ignoring_stop_signals():
        collector = MultiSyncCollector(
            factories, policy, cat_results=0,
            # atomic: the workers act with the weights of the last update_policy_weights_(), never a mix.
            weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
            # Otherwise TorchRL leaves this process (the learner) cores - K threads until shutdown.
            num_threads=torch.get_num_threads(), **common)
    # A run that stops on an exception would otherwise wait forever at exit for its workers.
    atexit.register(_shutdown_quietly, weakref.ref(collector))
    if directory is not None:
        # The workers have mapped the files (they built their envs before the constructor returned):
        # unlink them now, so that nothing is left in /dev/shm even if the run is killed.
        shutil.rmtree(directory, ignore_errors=True)
    return collector




@contextlib.contextmanager
def _started_ignoring_stop_signals(*signals: int):
    """Worker processes started inside the block never see ``signals`` (by default SIGINT and
    SIGTERM; they are blocked while the workers start, and a blocked signal stays blocked through
    spawn's exec): a Ctrl-C at a terminal reaches the whole process group, as a scheduler's SIGTERM
    reaches every process of a job, and only the learner is to act on it, finishing its batch (with
    the workers), checkpointing and shutting the workers down (``MultiSyncCollector``'s shutdown
    ends a worker that does not stop with SIGKILL). A signal during the start reaches the learner
    when the block ends."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, set(signals or (signal.SIGINT, signal.SIGTERM)))
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _cores_per_worker(workers: int) -> int:
    return max(1, len(os.sched_getaffinity(0)) // workers)


def _remote_collector(env: GraphEnv, policy, *, backend: str, launcher: str, ray_address: str | None,
                      slurm_kwargs: dict | None, workers: int, seed: int, spec: dict, append, device,
                      init_random_frames: int, common: dict, worker_collector_kwargs: dict):
    if torch.device(device).type != "cpu":
        raise ValueError(f"backend={backend!r} sends the policy to its workers as it is: it needs device='cpu' "
                         f"(got {device!r}); a GPU learner collects with backend='local'")
    if backend == "distributed" and launcher not in LAUNCHERS:
        raise ValueError(f"unknown launcher {launcher!r} for backend='distributed'; allowed: {LAUNCHERS}")
    normalizer = env.normalizer
    if normalizer is not None and not isinstance(normalizer, GraphObservationNorm):
        raise ValueError(f"backend={backend!r} normalises on the learner with one robot's normaliser; this env's is a "
                         f"{type(normalizer).__name__} (robots of several sizes): use normalize=None (env.normalize=none) "
                         "or backend='local'")
    workers_on_this_machine = ray_address is None if backend == "ray" else launcher == "mp"
    # Workers on this machine share its cores; elsewhere each takes the cores its process may use (None).
    threads = _cores_per_worker(workers) if workers_on_this_machine else None
    factories = [WorkerEnv.remote(spec, env.batch_size[0] // workers, worker_seed(seed, k), append=append,
                                  num_threads=threads) for k in range(workers)]
    collection_policy = policy if normalizer is None else NormalizedPolicy(policy, normalizer.clone())
    options = dict(sync=True, postproc=LearnerNormalization(normalizer), collector_kwargs=worker_collector_kwargs,
                   init_random_frames=init_random_frames or -1,  # None breaks their per-worker share
                   **common)
    # DistributedCollector builds and steps one worker's env here to shape its buffers, and the
    # factory sets torch's threads and seeds its generators for a worker: this process keeps its own.
    threads_here, rng_here = torch.get_num_threads(), (torch.get_rng_state(), np.random.get_state())
    if backend == "distributed":
        from torchrl.collectors.distributed import DistributedCollector

        # A free port here for local workers; TorchRL's (10003, or $TCP_PORT) for SLURM jobs.
        collector = DistributedCollector(factories, collection_policy, launcher=launcher, slurm_kwargs=slurm_kwargs,
                                         tcp_port=_free_port() if workers_on_this_machine else None, **options)
        collector.init_random_frames = init_random_frames  # a Trainer in a script of one's own reads it; this class does not set it
    else:
        try:
            from torchrl.collectors.distributed import RayCollector
            import ray  # noqa: F401
        except ImportError as error:
            raise ImportError("backend='ray' needs Ray: pip install ray") from error
        # No GPU: TorchRL's default asks a fifth of one where the learner has CUDA, and a worker that
        # cannot be placed waits forever; on a cluster one CPU each.
        # Here, a share of the cores (a fraction where there are more workers than cores).
        cpus = len(os.sched_getaffinity(0)) / workers if workers_on_this_machine else 1
        resources = {"num_cpus": cpus, "num_gpus": 0, "memory": 2 * 1024**3}
        collector = RayCollector(factories, collection_policy, remote_configs=resources,
                                 ray_init_config=None if ray_address is None else {"address": ray_address},
                                 **options)
        collector.update_policy_weights_()  # connects TorchRL's weight sync before the first batch, as it asks
    torch.set_num_threads(threads_here)
    torch.set_rng_state(rng_here[0])
    np.random.set_state(rng_here[1])
    atexit.register(_shutdown_quietly, weakref.ref(collector))
    return collector


def _free_port(tries: int = 100) -> int:
    """A TCP port free now whose next two (torch.distributed's store, TorchRL's weight store) are
    free too, all three below 65536: each is bound once to check it."""
    for _ in range(tries):
        with socket.socket() as probe:
            probe.bind(("localhost", 0))
            port = probe.getsockname()[1]
        if port + 2 < 65536 and all(_port_is_free(p) for p in (port, port + 1, port + 2)):
            return port
    raise RuntimeError(f"found no three free consecutive TCP ports on localhost in {tries} tries")


def _port_is_free(port: int) -> bool:
    with socket.socket() as probe:
        try:
            probe.bind(("localhost", port))
        except OSError:
            return False
    return True


def _shutdown_quietly(collector_ref) -> None:
    collector = collector_ref()
    if collector is not None:
        try:
            collector.shutdown()
        except Exception:  # already shut down
            pass
