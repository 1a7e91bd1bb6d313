"""Steps per second of the reaching tasks, batched with camera images, beside a raw render loop
and MuJoCo's own rollout, in one run.

    python benchmarks/reach_speed.py              # both robots, num_envs 1 and 20
    python benchmarks/reach_speed.py --steps 500

For each robot: (1) a raw loop of ``mujoco.Renderer`` renders of the task's scene at the image
size on one thread (``update_scene`` + ``render``, the buffer sized to the image, no shadows);
(2) ``gnnpolicy.make_env`` with images, random actions, at ``num_envs`` 1 and 20 (env steps per
second, every step rendering one image per env; (1) and the 20 envs each twice, in turn, and
averaged); (3) the same env without images, at 20, 200 and
1000 envs, against ``mujoco.rollout`` of the same model with the same number of threads and as
many physics steps (physics steps per second, an env step being ``frame_skip`` physics steps);
beside it the env's own stepper alone (``ReachBatch.step``: the physics and the numpy
observations, no TorchRL) and the bare ``BatchedMujocoEnv`` (TorchRL's step, no transforms), to
show where the time goes; and the most an env could reach through TorchRL's step: the share left
when the env's own step costs nothing (a no-op ``EnvBase`` of the same specs, its step
``step_and_maybe_reset`` as the others').
"""

from __future__ import annotations

import argparse
import os
import platform
import time

from gnnpolicy.process import process_settings, set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import gnnpolicy
import mujoco
import numpy as np
import torch
from mujoco import rollout
from torchrl.envs import EnvBase

from gnnpolicy.envs.reach import ArmReachEnv, PlanarReachEnv, gl_renderer

ROBOTS = {"gnnpolicy/PlanarReach-v0": PlanarReachEnv, "gnnpolicy/ArmReach-v0": ArmReachEnv}


def raw_renders(env_class, size: int, seconds: float = 3.0) -> float:
    env = env_class(image_size=size, pixels=False)
    env.reset(seed=0)
    renderer = gl_renderer(env.model, size)
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        renderer.update_scene(env.data, camera="top")
        renderer.render()
        count += 1
    rate = count / (time.perf_counter() - start)
    renderer.close()
    return rate


def env_steps(env_id: str, num_envs: int, steps: int, **kwargs) -> float:
    env = gnnpolicy.make_env(env_id, num_envs=num_envs, normalize=None, seed=0, **kwargs)
    td = env.reset()
    action = env.action_spec.rand()
    for _ in range(5):  # warm-up
        td["action"] = action
        _, td = env.step_and_maybe_reset(td)
    start = time.perf_counter()
    for _ in range(steps):
        td["action"] = env.action_spec.rand()
        _, td = env.step_and_maybe_reset(td)
    rate = steps * num_envs / (time.perf_counter() - start)
    env.close()
    return rate


def stepper_rate(env_id: str, num_envs: int, steps: int, *, bare: bool) -> float:
    """Env steps/s of the env's ``ReachBatch.step`` alone, or (``bare``) of the ``BatchedMujocoEnv``
    without make_env's transforms (TorchRL's ``step_and_maybe_reset``)."""
    base = gnnpolicy.make_env(env_id, num_envs=num_envs, normalize=None, seed=0, pixels=False).base_env
    rng = np.random.default_rng(0)
    low, high = base.action_spec.space.low.numpy(), base.action_spec.space.high.numpy()
    actions = [rng.uniform(low, high) for _ in range(steps)]
    td = base.reset()
    start = time.perf_counter()
    for action in actions:
        if bare:
            td["action"] = torch.from_numpy(action).float()
            _, td = base.step_and_maybe_reset(td)
        else:
            base._batch.step(action, base.run_chunks)
    rate = steps * num_envs / (time.perf_counter() - start)
    base.close()
    return rate


class NoOpEnv(EnvBase):
    """An env with ``base``'s specs whose step does nothing: what TorchRL's own step costs."""

    def __init__(self, base):
        super().__init__(batch_size=base.batch_size)
        self.observation_spec, self.action_spec = base.observation_spec.clone(), base.action_spec.clone()
        self.reward_spec, self.done_spec = base.reward_spec.clone(), base.done_spec.clone()
        self._reset_out = self.full_observation_spec.zero().update(self.full_done_spec.zero())
        self._step_out = self._reset_out.clone().update(self.full_reward_spec.zero())

    def _reset(self, tensordict=None, **kwargs):
        return self._reset_out.clone()

    def _step(self, tensordict):
        return self._step_out.clone()

    def _set_seed(self, seed):
        pass


def noop_rate(env_id: str, num_envs: int, steps: int) -> float:
    """Env steps/s of :class:`NoOpEnv` with the bare env's specs, stepped as :func:`stepper_rate` does."""
    base = gnnpolicy.make_env(env_id, num_envs=num_envs, normalize=None, seed=0, pixels=False).base_env
    env = NoOpEnv(base)
    base.close()
    actions = [env.action_spec.rand() for _ in range(steps)]
    td = env.reset()
    start = time.perf_counter()
    for action in actions:
        td["action"] = action
        _, td = env.step_and_maybe_reset(td)
    return steps * num_envs / (time.perf_counter() - start)


def rollout_rate(env_class, num_envs: int, threads: int, physics_steps: int) -> float:
    env = env_class(pixels=False)
    env.reset(seed=0)
    model, datas = env.model, [mujoco.MjData(env.model) for _ in range(threads)]
    state = np.zeros((num_envs, mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)))
    for i in range(num_envs):
        mujoco.mj_getState(model, env.data, state[i], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    control = np.random.default_rng(0).uniform(-1, 1, (num_envs, physics_steps, model.nu))
    with rollout.Rollout(nthread=threads) as runner:
        runner.rollout([model] * num_envs, datas, state, control)  # warm-up
        start = time.perf_counter()
        runner.rollout([model] * num_envs, datas, state, control)
        return num_envs * physics_steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300, help="env steps per measurement")
    parser.add_argument("--size", type=int, default=100, help="image size")
    args = parser.parse_args()
    threads = min(os.cpu_count() or 1, 20)
    rows = []
    for env_id, env_class in ROBOTS.items():
        # the render rate and the 20-env rate taken in turn, twice, and averaged: this machine's
        # speed drifts within a run, and the target is their ratio
        raw_a = raw_renders(env_class, args.size)
        twenty_a = env_steps(env_id, 20, args.steps, image_size=args.size)
        one = env_steps(env_id, 1, args.steps, image_size=args.size)
        raw_b = raw_renders(env_class, args.size)
        twenty_b = env_steps(env_id, 20, args.steps, image_size=args.size)
        raw, twenty = (raw_a + raw_b) / 2, (twenty_a + twenty_b) / 2
        print(f"{env_id}: raw renders/s {raw_a:.0f}, {raw_b:.0f}; 20 envs with images {twenty_a:.0f}, {twenty_b:.0f}")
        for envs in (20, 200, 1000):
            physics = env_steps(env_id, envs, args.steps, pixels=False) * 5
            raw_physics = rollout_rate(env_class, envs, threads, args.steps * 5)
            alone = stepper_rate(env_id, envs, args.steps, bare=False) * 5
            bare = stepper_rate(env_id, envs, args.steps, bare=True) * 5
            # seconds per batched step: the rollout's physics, and TorchRL's step of an env that does nothing
            physics_time, noop_time = envs * 5 / raw_physics, envs / noop_rate(env_id, envs, args.steps)
            rows.append((env_id, raw, one, twenty, twenty / raw, envs, physics, raw_physics, physics / raw_physics,
                         alone / raw_physics, bare / raw_physics, physics_time / (physics_time + noop_time)))
    print(f"\n# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
          f"mujoco {mujoco.__version__}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}, LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS')}; "
          f"{args.size}x{args.size} images")
    print(f"# {process_settings()}")
    print("| robot | raw renders/s (1 thread) | env steps/s, 1 env | env steps/s, 20 envs | 20 envs / raw renders "
          f"| envs, no images | physics steps/s | mujoco.rollout, {threads} threads | share | share: stepper alone "
          "| share: bare env | share at most, through TorchRL's step |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for env_id, raw, one, twenty, ratio, envs, physics, raw_physics, share, alone, bare, bound in rows:
        print(f"| {env_id} | {raw:.0f} | {one:.0f} | {twenty:.0f} | {ratio:.2f}x | {envs} | {physics:.0f} | "
              f"{raw_physics:.0f} | {share:.0%} | {alone:.0%} | {bare:.0%} | {bound:.0%} |")


if __name__ == "__main__":
    main()
