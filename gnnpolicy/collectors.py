"""Collectors over gnnpolicy envs: one process, or K worker processes with TorchRL's own
``MultiSyncCollector``, all of them updating one set of observation statistics."""

from __future__ import annotations

import atexit
import multiprocessing
import os
import shutil
import tempfile
import weakref
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import Transform
from torchrl.weight_update import SharedMemWeightSyncScheme

from gnnpolicy.make import GraphEnv
from gnnpolicy.runs import build_env


class WorkerEnv:
    """A picklable env factory for a collector worker: :func:`~gnnpolicy.runs.build_env` of
    ``spec`` with ``num_envs`` copies, its normaliser reading and updating ``statistics`` (the
    memory-mapped tensors of the main process's normaliser, ``share_statistics``), then ``append`` transforms (classes or
    other picklable callables returning a transform). The worker's torch and numpy generators
    are seeded with ``seed`` too (its action sampling)."""

    def __init__(self, spec: dict, num_envs: int, seed: int, *, statistics: dict | None = None, lock=None,
                 append: Sequence[Callable[[], Transform]] = (), num_threads: int | None = None):
        self.spec, self.num_envs, self.seed = spec, num_envs, seed
        self.statistics, self.lock, self.append, self.num_threads = statistics, lock, tuple(append), num_threads

    def __call__(self) -> GraphEnv:
        torch.manual_seed(self.seed)
        np.random.seed(self.seed % 2**32)
        env = build_env(self.spec, num_envs=self.num_envs, seed=self.seed, num_threads=self.num_threads)
        if self.statistics is not None:
            env.normalizer.use_statistics(self.statistics, self.lock)
        for make_transform in self.append:
            env.append_transform(make_transform())
        return env


def make_collector(env: GraphEnv, policy, *, frames_per_batch: int, total_frames: int, workers: int = 1,
                   seed: int = 0, spec: dict | None = None, append: Sequence[Callable[[], Transform]] = (),
                   device: torch.device | str = "cpu", init_random_frames: int = 0):
    """A TorchRL collector of ``policy`` on ``env``'s robots; batches are ``[num_envs, T]``.

    ``workers=1``: TorchRL's ``Collector`` steps ``env`` in this process. ``workers=K``:
    ``MultiSyncCollector`` runs K processes, each stepping ``env.batch_size[0] / K`` robots of
    its own (built from ``spec``, seeded ``seed + 100_003 * (k + 1)``, with the ``append``
    transforms that ``env`` has too), and concatenates their batches along the env dimension;
    ``env`` itself is not stepped, but its normaliser's statistics move into memory-mapped files
    (``GraphObservationNorm.share_statistics``, under ``/dev/shm``) and every worker's
    normaliser updates them under one lock, so evaluation and checkpoints read ``env.normalizer``
    as with one process. Weights reach the workers with TorchRL's own
    ``collector.update_policy_weights_()``. ``init_random_frames``: the first frames act with
    random actions from the action spec (TorchRL's, for off-policy runs).
    """
    common = dict(frames_per_batch=frames_per_batch, total_frames=total_frames, policy_device=device,
                  storing_device=device, env_device="cpu",
                  init_random_frames=init_random_frames or None,
                  auto_register_policy_transforms=False)  # the GGNN's GRU runs within a step: no recurrent state
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    if workers == 1:
        return Collector(env, policy, **common)
    num_envs = env.batch_size[0]
    if num_envs % workers or frames_per_batch % num_envs:
        raise ValueError(
            f"{workers} workers need env.num_envs ({num_envs}) to be a multiple of the workers and frames per "
            f"batch ({frames_per_batch}) a multiple of env.num_envs"
        )
    if spec is None:
        raise ValueError("workers > 1 need the env's spec (gnnpolicy.runs.env_spec) to build the workers' envs")
    statistics, lock, directory = None, None, None
    if env.normalizer is not None:
        shm = Path("/dev/shm")
        directory = tempfile.mkdtemp(prefix="gnnpolicy-stats-", dir=shm if shm.is_dir() else None)
        statistics = env.normalizer.share_statistics(directory)
        lock = multiprocessing.get_context("spawn").Lock()
    cores = max(1, len(os.sched_getaffinity(0)) // workers)
    # The stride keeps worker seeds clear of the recipe's evaluation seeds (seed + 10_000, + 20_000).
    factories = [WorkerEnv(spec, num_envs // workers, seed + 100_003 * (k + 1), statistics=statistics, lock=lock,
                           append=append, num_threads=cores) for k in range(workers)]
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


def _shutdown_quietly(collector_ref) -> None:
    collector = collector_ref()
    if collector is not None:
        try:
            collector.shutdown()
        except Exception:  # already shut down
            pass
