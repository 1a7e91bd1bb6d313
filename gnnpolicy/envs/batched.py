"""A batch of MuJoCo robots stepped on worker threads, as one TorchRL environment."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, wait

import mujoco
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from gymnasium.utils import seeding
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

__all__ = ["BatchedMujocoEnv"]


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS tells it, else all)."""
    affinity = getattr(os, "sched_getaffinity", None)
    return len(affinity(0)) if affinity is not None else (os.cpu_count() or 1)


class BatchedMujocoEnv(EnvBase):
    """``num_envs`` copies of a Gymnasium MuJoCo env, stepped together on worker threads.

    MuJoCo releases the GIL while it integrates, so the copies step in parallel on
    ``num_threads`` threads in one process: no pipes, no shared memory, no copies of the
    policy. When the Gymnasium env class provides ``make_batch(envs, num_threads)`` (gnnpolicy's
    reaching tasks do), the stepper it returns steps all copies together (``mujoco.batch``) and
    keeps their state between steps; the copies' ``MjData`` are brought up to date whenever
    :attr:`envs` is read. When it provides ``batch_step(envs, actions, run_chunks)``
    (gnnpolicy's Centipede does), only the physics runs on the threads and the observation,
    reward and termination are computed for the whole batch at once in numpy; otherwise
    each copy's own ``step`` runs on the threads.

    Actions are clipped to the action space's bounds before they reach the robots (a Gaussian
    policy's samples leave them); the tensordict keeps the unclipped sample. A NaN or infinite
    action raises a ``ValueError`` naming the env (MuJoCo would silently reset the physics).

    The time limit is a truncation (``truncated=True``, ``terminated=False``), so GAE and
    TD losses bootstrap through it. Sub-envs are reset by TorchRL's partial ``_reset`` mask.

    A ``Dict`` observation space (the reaching tasks) gives one key per entry; ``pixels``
    (uint8 camera images, ``[num_envs, H, W, C]``, TorchRL's pixel convention) are rendered in the
    batched step on the worker threads, one ``mujoco.Renderer`` per thread (an EGL context is
    current on one thread only), the calling thread's made first, here.

    Args:
        make_env: a callable that returns a new (unwrapped) Gymnasium ``MujocoEnv``.
        num_envs: number of copies; the env's batch size is ``[num_envs]``.
        max_episode_steps: steps after which an episode is truncated (``None``: never).
        num_threads: worker threads; default ``min(cores this process may run on, num_envs)``
            (the CPU affinity, which ``taskset`` or a container's cpuset narrows).
        device: device of the output tensors (the physics runs on the CPU).

    Example:
        >>> import gymnasium as gym
        >>> import gnnpolicy
        >>> env = BatchedMujocoEnv(
        ...     lambda: gym.make("gnnpolicy/Centipede-6-v0").unwrapped, num_envs=4,
        ...     max_episode_steps=1000)
        >>> env.rollout(3, break_when_any_done=False).shape
        torch.Size([4, 3])
    """

    def __init__(
        self,
        make_env: Callable[[], MujocoEnv],
        num_envs: int,
        *,
        max_episode_steps: int | None = None,
        num_threads: int | None = None,
        device: torch.device | str | None = None,
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self._batch = None  # the env class's stepper of all copies, if it has one (below)
        self._reread_envs = False  # whether the copies were handed out since the batch last read them
        self._envs: list[MujocoEnv] = [make_env() for _ in range(num_envs)]
        first = self._envs[0]
        if not isinstance(first, MujocoEnv):
            raise TypeError(
                f"make_env must return an unwrapped Gymnasium MujocoEnv, got {type(first).__name__}"
            )
        self.num_envs = num_envs
        self.max_episode_steps = max_episode_steps
        self.num_threads = max(1, min(num_threads or usable_cores(), num_envs))
        # The calling thread works beside the pool's threads (run_chunks).
        self._pool = ThreadPoolExecutor(self.num_threads - 1) if self.num_threads > 1 else None
        self._batch_step = getattr(type(first), "batch_step", None)
        make_batch = getattr(type(first), "make_batch", None)

        self._dict_obs = isinstance(first.observation_space, spaces.Dict)
        if self._dict_obs:
            self._obs_spaces = dict(first.observation_space.spaces)
            self._obs = {k: np.zeros((num_envs, *space.shape), dtype=space.dtype) for k, space in self._obs_spaces.items()}
            if "pixels" in self._obs_spaces:
                self._renderers: dict[int, mujoco.Renderer] = {}  # by thread
                self._thread_renderer()  # the first context, made on this thread before the workers
                for env in self._envs:
                    env.renderer_provider = self._thread_renderer
            observation_spec = Composite(
                {k: (Bounded(0, 255, shape=(num_envs, *space.shape), dtype=torch.uint8, device=self.device)
                     if space.dtype == np.uint8 else
                     Unbounded(shape=(num_envs, *space.shape), dtype=torch.float32, device=self.device))
                 for k, space in self._obs_spaces.items()},
                shape=(num_envs,),
            )
        else:
            obs_size = int(np.prod(first.observation_space.shape))
            self._obs = np.zeros((num_envs, obs_size))
            observation_spec = Composite(
                observation=Unbounded(shape=(num_envs, obs_size), dtype=torch.float32, device=self.device),
                shape=(num_envs,),
            )
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        low, high = first.action_space.low, first.action_space.high
        self._action_low, self._action_high = low.astype(np.float64), high.astype(np.float64)
        self.observation_spec = observation_spec
        self.action_spec = Bounded(
            low=torch.as_tensor(low).expand(num_envs, -1),
            high=torch.as_tensor(high).expand(num_envs, -1),
            shape=(num_envs, len(low)),
            dtype=torch.float32,
            device=self.device,
        )
        self._batch = make_batch(self._envs, self.num_threads) if make_batch is not None else None
        self.reward_spec = Unbounded(shape=(num_envs, 1), dtype=torch.float32, device=self.device)
        flag = Categorical(2, shape=(num_envs, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=(num_envs,)
        )

    def _thread_renderer(self):
        """This thread's renderer of the copies' (identical) model."""
        renderer = self._renderers.get(threading.get_ident())
        if renderer is None:
            from gnnpolicy.envs.reach import gl_renderer

            first = self._envs[0]
            renderer = self._renderers[threading.get_ident()] = gl_renderer(first.model, first.image_size)
        return renderer

    @property
    def envs(self) -> list[MujocoEnv]:
        """The Gymnasium copies, their ``MjData`` up to date. What is written to them before the
        next step (a state, a target) is what the next step starts from. With a stepper of all
        copies (``make_batch``), read it again after each step: a copy's ``MjData`` held from
        before lags the batch."""
        if self._batch is not None:
            self._batch.write_envs()
            self._reread_envs = True
        return self._envs

    @property
    def model(self):
        """The first copy's MuJoCo model (each copy compiles its own, identical one)."""
        return self._envs[0].model

    # The integration state, the episode clocks and the random generators: all a copy needs to
    # go on exactly as it would have. xpos/xipos are saved too: a step reads the body positions
    # that the previous step left, which mj_forward on the restored state would recompute.
    # (The reaching tasks' copies hold no contact forces: their cfrc_ext is whatever is left.)
    _STATE_SIG = mujoco.mjtState.mjSTATE_INTEGRATION

    def get_sim_state(self) -> dict:
        """The state of every copy (physics, step counters, random generators), for
        checkpoints; :meth:`set_sim_state` restores it. Plain tensors and Python values."""
        size = mujoco.mj_stateSize(self.model, self._STATE_SIG)
        physics = np.zeros((self.num_envs, size))
        for i, env in enumerate(self.envs):
            mujoco.mj_getState(env.model, env.data, physics[i], self._STATE_SIG)
        return {
            "physics": torch.from_numpy(physics),
            "xpos": torch.from_numpy(np.stack([env.data.xpos for env in self.envs])),
            "xipos": torch.from_numpy(np.stack([env.data.xipos for env in self.envs])),
            "cfrc_ext": torch.from_numpy(np.stack([env.data.cfrc_ext for env in self.envs])),
            "elapsed": torch.from_numpy(self._elapsed.copy()),
            "obs": ({k: torch.from_numpy(v.copy()) for k, v in self._obs.items()} if self._dict_obs
                    else torch.from_numpy(np.asarray(self._obs, dtype=np.float64).copy())),
            "rng": [env.np_random.bit_generator.state for env in self.envs],
        }

    def set_sim_state(self, state: dict) -> None:
        """Restore what :meth:`get_sim_state` returned (same robot, same number of copies)."""
        physics = state["physics"].numpy()
        size = mujoco.mj_stateSize(self.model, self._STATE_SIG)
        if physics.shape != (self.num_envs, size):
            raise ValueError(
                f"the saved state is of {physics.shape[0]} copies with {physics.shape[1]} values each; "
                f"this env has {self.num_envs} copies with {size}"
            )
        for i, env in enumerate(self._envs):
            mujoco.mj_setState(env.model, env.data, np.ascontiguousarray(physics[i]), self._STATE_SIG)
            mujoco.mj_forward(env.model, env.data)
            env.data.xpos[:] = state["xpos"][i].numpy()
            env.data.xipos[:] = state["xipos"][i].numpy()
            env.data.cfrc_ext[:] = state["cfrc_ext"][i].numpy()
            env.np_random.bit_generator.state = state["rng"][i]
            if hasattr(env, "restore_from_data"):  # state an env keeps beside mjData (a target)
                env.restore_from_data()
        if self._batch is not None:
            self._batch.read_envs(range(self.num_envs))
        self._elapsed[:] = state["elapsed"].numpy()
        self._obs = ({k: v.numpy().copy() for k, v in state["obs"].items()} if self._dict_obs
                     else state["obs"].numpy().copy())

    def run_chunks(self, fn: Callable[[int, int], object]) -> list:
        """Call ``fn(start, stop)`` on slices of the envs that cover them in order, on all the
        threads, and return the results in the slices' order.

        With more than one thread the slices are one env each, and each thread takes the next one
        when it is done with its last, so a thread that starts late does less. A pool thread that
        was asleep can start late, when torch's OpenMP threads are still spinning on the core after
        the policy's forward; fixed shares would wait for it.
        """
        if self._pool is None:
            return [fn(0, self.num_envs)]
        results: list = [None] * self.num_envs
        slices = iter(range(self.num_envs))
        lock = threading.Lock()

        def work() -> None:
            try:
                while True:
                    with lock:
                        i = next(slices, None)
                    if i is None:
                        return
                    results[i] = fn(i, i + 1)
            except BaseException:
                with lock:  # after an error the other threads take no more envs
                    for _ in slices:
                        pass
                raise

        futures = [self._pool.submit(work) for _ in range(self.num_threads - 1)]
        try:
            work()
        finally:
            # cancel() succeeds only on a call no thread has started: it took no env and never will,
            # so the step does not wait for a late thread to wake when nothing is left
            started = [future for future in futures if not future.cancel()]
            wait(started)  # no thread still steps an env once this returns or raises
        for future in started:
            future.result()
        return results

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get("action").detach().to("cpu", torch.float64).numpy()
        finite = np.isfinite(actions)
        if not finite.all():  # MuJoCo would reset the physics silently: the robot would jump to its start
            rows = np.flatnonzero(~finite.all(axis=-1)).tolist()
            raise ValueError(f"the action of env(s) {rows} has non-finite entries ({actions[rows[0]].tolist()}); "
                             "a NaN or inf action reaches no robot (check the policy's outputs)")
        # A Gaussian policy's samples leave the bounds; the robot gets (and is charged for)
        # the clipped command, while the tensordict keeps the sample for its log-prob.
        actions = np.clip(actions, self._action_low, self._action_high)
        if self._batch is not None:
            if self._reread_envs:  # someone had the copies: take what they may have written
                self._batch.read_envs(range(self.num_envs))
                self._reread_envs = False
            obs, reward, terminated = self._batch.step(actions, self.run_chunks)
        elif self._batch_step is not None:
            obs, reward, terminated = self._batch_step(self._envs, actions, self.run_chunks)
        else:
            def step(start: int, stop: int):
                return [self._envs[i].step(actions[i])[:3] for i in range(start, stop)]

            results = [r for chunk in self.run_chunks(step) for r in chunk]
            obs = self._stack([r[0] for r in results])
            reward = np.array([r[1] for r in results], dtype=np.float64)
            terminated = np.array([r[2] for r in results], dtype=bool)
        self._obs = obs
        self._elapsed += 1
        truncated = np.zeros(self.num_envs, dtype=bool)
        if self.max_episode_steps is not None:
            truncated = (self._elapsed >= self.max_episode_steps) & ~terminated
        return self._output(obs, reward=reward, terminated=terminated, truncated=truncated)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        indices = (
            range(self.num_envs) if mask is None else mask.reshape(-1).nonzero().reshape(-1).tolist()
        )
        for i in indices:
            obs = self._envs[i].reset()[0]
            if self._dict_obs:
                for k, v in obs.items():
                    self._obs[k][i] = v
            else:
                self._obs[i] = obs
            self._elapsed[i] = 0
        if self._batch is not None:
            self._batch.read_envs(indices)
        flags = np.zeros(self.num_envs, dtype=bool)
        return self._output(self._obs, terminated=flags, truncated=flags)

    def _output(self, obs, *, terminated, truncated, reward=None) -> TensorDictBase:
        def flag(x):
            return torch.from_numpy(np.ascontiguousarray(x)).reshape(self.num_envs, 1)

        if self._dict_obs:
            # copies: a later partial reset writes into these arrays
            out = {k: torch.from_numpy(np.array(v, dtype=np.uint8 if v.dtype == np.uint8 else np.float32))
                   for k, v in obs.items()}
        else:
            out = {"observation": torch.from_numpy(np.asarray(obs, dtype=np.float32))}
        out |= {
            "terminated": flag(terminated),
            "truncated": flag(truncated),
            "done": flag(terminated | truncated),
        }
        if reward is not None:
            out["reward"] = torch.from_numpy(np.asarray(reward, dtype=np.float32)).reshape(-1, 1)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _stack(self, observations: list):
        if self._dict_obs:
            return {k: np.stack([o[k] for o in observations]) for k in self._obs_spaces}
        return np.stack(observations)

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            return
        for i, env in enumerate(self._envs):
            # The same generator that env.reset(seed=seed + i) makes, without resetting.
            env.np_random, _ = seeding.np_random(seed + i)
            env.action_space.seed(seed + i)

    def _close_renderers(self) -> None:
        """Close each thread's renderer on its own thread (its EGL context is current there only)."""
        renderers = getattr(self, "_renderers", None)
        if not renderers:
            return

        def close_own(barrier=None):
            if barrier is not None:
                barrier.wait(timeout=30)  # every worker holds one task: each thread closes its own
            renderer = renderers.pop(threading.get_ident(), None)
            if renderer is not None:
                renderer.close()

        if self._pool is not None:
            barrier = threading.Barrier(self.num_threads - 1)
            for future in [self._pool.submit(close_own, barrier) for _ in range(self.num_threads - 1)]:
                future.result()
        close_own()

    def close(self, *, raise_if_closed: bool = True) -> None:
        self._close_renderers()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        for env in self._envs:
            env.close()
        self._batch = None  # (mujoco.batch's threads end with it)
        super().close(raise_if_closed=raise_if_closed)
