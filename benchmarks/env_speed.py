"""Env steps per second with random actions: gnnpolicy's batched env beside Gymnasium's vector
envs and the raw physics limit (``mujoco.rollout``), on the same Centipede model.

    python benchmarks/env_speed.py                 # Centipede-6 and -8, num_envs 1, 8, 32
    python benchmarks/env_speed.py --legs 6 --num-envs 32 --seconds 5

One env step is 5 physics steps (frame_skip 5). The gnnpolicy env includes the graph
observation and per-element normalisation, and resets the robots that fall (as a collector
does); the raw limit steps the physics only, from a healthy start, with no resets.
"""

from __future__ import annotations

from gnnpolicy.process import process_settings, set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import gnnpolicy

import argparse
import json
import os
import platform
import statistics
import time

import gymnasium as gym
import mujoco
import numpy as np
import torch
from mujoco import rollout


FRAME_SKIP = 5


def timed(step, batch: int, seconds: float) -> float:
    """Env steps per second of ``step()`` (one call steps ``batch`` envs)."""
    for _ in range(3):  # warm up
        step()
    calls, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        step()
        calls += 1
    return calls * batch / elapsed


def raw_limit(env_id: str, num_envs: int, seconds: float, threads: int) -> float:
    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    model = env.model
    state = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(model, env.data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    nstep = 100 * FRAME_SKIP
    init = np.tile(state, (num_envs, 1))
    ctrl = np.random.default_rng(0).uniform(-1, 1, (num_envs, nstep, model.nu))
    datas = [mujoco.MjData(model) for _ in range(threads)]
    with rollout.Rollout(nthread=threads) as runner:
        def step():
            runner.rollout([model] * num_envs, datas, init, ctrl, nstep=nstep)

        # one call is 100 env steps of each of the num_envs robots
        return timed(step, num_envs * 100, seconds)


def gymnasium_vector(env_id: str, num_envs: int, seconds: float, mode: str) -> float:
    envs = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode)
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    shape = envs.action_space.shape

    def step():
        envs.step(rng.uniform(-1, 1, shape))

    try:
        return timed(step, num_envs, seconds)
    finally:
        envs.close()


def gnnpolicy_env(env_id: str, num_envs: int, seconds: float) -> float:
    env = gnnpolicy.make_env(env_id, num_envs=num_envs, normalize="element", seed=0)
    td = env.reset()

    def step():
        nonlocal td
        td["action"] = env.action_spec.rand()
        _, td = env.step_and_maybe_reset(td)

    try:
        return timed(step, num_envs, seconds)
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--legs", type=int, nargs="+", default=[6, 8])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 8, 32])
    parser.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    parser.add_argument("--rounds", type=int, default=3,
                        help="raw and gnnpolicy are measured in alternating rounds; medians are reported")
    parser.add_argument("--threads", type=int, default=os.cpu_count(), help="mujoco.rollout threads")
    parser.add_argument("--json", help="also write the rows to this file")
    args = parser.parse_args()

    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"torch {torch.__version__}, mujoco {mujoco.__version__}, gymnasium {gym.__version__}")
    print(f"# {process_settings()}")
    header = ("| robot | num_envs | raw limit (mujoco.rollout) | Gymnasium sync vector | "
              "Gymnasium async vector | gnnpolicy env | gnnpolicy / raw |")
    print(header)
    print("|" + "---|" * 7)
    rows = []
    for legs in args.legs:
        env_id = f"gnnpolicy/Centipede-{legs}-v0"
        for n in args.num_envs:
            raw, ours = [], []
            for _ in range(args.rounds):  # alternate, so that drifts of the machine hit both
                raw.append(raw_limit(env_id, n, args.seconds, args.threads))
                ours.append(gnnpolicy_env(env_id, n, args.seconds))
            row = {
                "robot": f"Centipede-{legs}",
                "num_envs": n,
                "raw": statistics.median(raw),
                "gym_sync": gymnasium_vector(env_id, n, args.seconds, "sync"),
                "gym_async": gymnasium_vector(env_id, n, args.seconds, "async"),
                "gnnpolicy": statistics.median(ours),
                "raw_rounds": raw,
                "gnnpolicy_rounds": ours,
            }
            rows.append(row)
            print(f"| {row['robot']} | {n} | {row['raw']:.0f} | {row['gym_sync']:.0f} | "
                  f"{row['gym_async']:.0f} | {row['gnnpolicy']:.0f} | {row['gnnpolicy'] / row['raw']:.0%} |",
                  flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
