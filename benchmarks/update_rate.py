"""How close the GGNN's training updates come to the machine's arithmetic rate, in one run.

    python benchmarks/update_rate.py                 # fp32 (and bf16) matrix rates, then the updates
    python benchmarks/update_rate.py --no-compile    # eager only (no minute-long compiles)
    python benchmarks/update_rate.py --device cuda   # the same on a GPU
    python benchmarks/update_rate.py --no-compile --minibatch 64 256 1024   # (b) at larger minibatches

Measures, on this machine and in this process:
1. The matrix-product rate: a large square fp32 product, the GRU's own shape at a PPO
   minibatch of 64 ([64 * 17 nodes, 64] @ [64, 192]), and bf16 where the hardware has it
   (AMX / AVX512-BF16 on CPU, CUDA).
2. The FLOPs of each update, counted from the shapes of the matrix products that run
   (torch's flop formulas in ``torch.utils.flop_counter``: matmuls only, element-wise work not
   counted).
3. The achieved rate of (a) the GGNN propagation layer (forward + backward), (b) one PPO
   minibatch of the recipe through ``ClipPPOLoss`` (forward, backward, clip, Adam: the recipe's
   own ``GradientStep``, eager and compiled), (c) a TD3-style update at batch 256: a GGNN actor
   and two GGNN Q networks (the action as an extra feature of its motor's node, mean-pooled),
   targets evaluated without gradients, critic step every update and actor step every second
   (TD3's policy delay), eager and compiled. Each as FLOP/s and as a share of the fp32 rate of
   the large product, measured at the start and again at the end of the run (the higher of the
   two: a first-timed product once came out a third below the same product timed later).
"""

from __future__ import annotations

from gnnpolicy.process import process_settings, set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import gnnpolicy

import argparse
import copy
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry

from gnnpolicy.nn import GGNN
from gnnpolicy.training import import_recipe
from gnnpolicy.training.precision import native_bf16

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "ppo_centipede.py"


def cpu_model() -> str:
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def timed(fn, seconds: float = 2.0, device: torch.device = torch.device("cpu")) -> float:
    """Median seconds per call of ``fn``, after warm-up, over about ``seconds``."""
    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()
    for _ in range(3):
        fn()
    sync()
    times, total = [], 0.0
    while total < seconds or len(times) < 5:
        start = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - start)
        total += times[-1]
    return statistics.median(times)


class MatmulFlops(TorchDispatchMode):
    """FLOPs of the ops that run, from their shapes (torch's own flop formulas: matmuls,
    convolutions). ``FlopCounterMode`` itself trips over TensorDict modules in its module
    tracker, which this does not need."""

    def __init__(self):
        super().__init__()
        self.total = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        if func._overloadpacket in flop_registry:
            self.total += flop_registry[func._overloadpacket](*args, **kwargs, out_val=out)
        return out


def counted_flops(fn) -> int:
    with MatmulFlops() as counter:
        fn()
    return counter.total


def matmul_rate(m: int, k: int, n: int, dtype: torch.dtype, device: torch.device) -> float:
    a = torch.randn(m, k, device=device, dtype=dtype)
    b = torch.randn(k, n, device=device, dtype=dtype)
    return 2 * m * k * n / timed(lambda: a @ b, device=device)


def load_recipe():
    return import_recipe(RECIPE)


def ppo_minibatch(device: torch.device, compile: bool, minibatch_size: int = 64):
    """The recipe's gradient step on one minibatch of collected data: (step fn, flop fn, batch size)."""
    from torchrl.collectors import Collector

    recipe = load_recipe()
    cfg = recipe.config([f"optim.compile={compile}", f"device={device.type}", f"optim.minibatch_size={minibatch_size}"])
    run = recipe.build(cfg, device)
    collector = Collector(run.env, run.actor, frames_per_batch=cfg.collector.frames_per_batch,
                          total_frames=cfg.collector.frames_per_batch, policy_device=device,
                          storing_device=device, env_device="cpu", auto_register_policy_transforms=False)
    data = next(iter(collector))
    collector.shutdown()
    run.eval_env.close()
    with torch.no_grad():
        run.advantage(data)
    batch = data.reshape(-1)[: cfg.optim.minibatch_size].clone()

    def flops():
        out = run.loss_module(batch)
        (out["loss_objective"] + out["loss_critic"]).backward()

    return (lambda: run.update(batch)), flops, cfg.optim.minibatch_size


class GGNNQ(torch.nn.Module):
    """A stand-in TD3 Q network: the action as an extra feature of its motor's node, GGNN, mean pool."""

    def __init__(self, graph, in_features: int, num_steps: int):
        super().__init__()
        self.ggnn = GGNN(graph, in_features + 1, 1, num_steps=num_steps, readout="mean")
        scatter = torch.zeros(graph.num_actions, graph.num_nodes)
        scatter[torch.arange(graph.num_actions), graph.actuator_nodes] = 1.0
        self.register_buffer("scatter", scatter)

    def forward(self, node_obs, action):
        return self.ggnn(torch.cat([node_obs, (action @ self.scatter).unsqueeze(-1)], dim=-1))


def td3_update(device: torch.device, compile: bool, batch_size: int = 256, num_steps: int = 4):
    """A TD3-style update (critic step; actor step every second update) at ``batch_size``."""
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=1)
    graph, features = env.graph, env.obs_map.num_features
    env.close()
    actor = GGNN(graph, features, 1, num_steps=num_steps).to(device)
    qs = torch.nn.ModuleList(GGNNQ(graph, features, num_steps) for _ in range(2)).to(device)
    actor_target, qs_target = copy.deepcopy(actor), copy.deepcopy(qs)
    actuators = graph.actuator_nodes.to(device)
    critic_optim = torch.optim.Adam(qs.parameters(), lr=3e-4, fused=True)
    actor_optim = torch.optim.Adam(actor.parameters(), lr=3e-4, fused=True)
    n = graph.num_nodes
    obs = torch.randn(batch_size, n, features, device=device)
    next_obs = torch.randn(batch_size, n, features, device=device)
    action = torch.rand(batch_size, graph.num_actions, device=device) * 2 - 1
    reward = torch.randn(batch_size, 1, device=device)

    def act(net, node_obs):
        return torch.tanh(net(node_obs).squeeze(-1)[..., actuators])

    def critic_grads():
        with torch.no_grad():
            noise = (torch.randn_like(action) * 0.2).clamp(-0.5, 0.5)
            next_action = (act(actor_target, next_obs) + noise).clamp(-1, 1)
            target = reward + 0.99 * torch.minimum(*(q(next_obs, next_action) for q in qs_target))
        loss = sum((q(obs, action) - target).pow(2).mean() for q in qs)
        loss.backward()
        return loss.detach()

    def actor_grads():
        loss = -qs[0](obs, act(actor, obs)).mean()
        loss.backward()
        return loss.detach()

    critic_fn = torch.compile(critic_grads) if compile else critic_grads
    actor_fn = torch.compile(actor_grads) if compile else actor_grads

    def critic_step():
        critic_optim.zero_grad(set_to_none=True)
        critic_fn()
        critic_optim.step()

    def actor_step():
        actor_optim.zero_grad(set_to_none=True)
        actor_fn()
        actor_optim.step()
        with torch.no_grad():
            for net, target in ((actor, actor_target), (qs, qs_target)):
                torch._foreach_lerp_(list(target.parameters()), list(net.parameters()), 0.005)

    return critic_step, actor_step, critic_grads, actor_grads


def ggnn_layer(device: torch.device, batch_size: int = 64):
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=1)
    net = GGNN(env.graph, env.obs_map.num_features, 1).to(device)
    env.close()
    x = torch.randn(batch_size, env.graph.num_nodes, 64, device=device, requires_grad=True)

    def step():
        net.propagation(x, net.adjacency, net.edge_types).sum().backward()

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--no-compile", action="store_true", help="eager rows only")
    parser.add_argument("--minibatch", type=int, nargs="+", default=[64],
                        help="PPO minibatch sizes for (b) (the recipe's default: 64; at most collector.frames_per_batch)")
    parser.add_argument("--no-td3", action="store_true", help="leave out (c)")
    args = parser.parse_args()
    frames_per_batch = load_recipe().Config().collector.frames_per_batch
    wrong = [m for m in args.minibatch if not 1 <= m <= frames_per_batch]
    if wrong:
        parser.error(f"--minibatch {wrong}: each size must be between 1 and the recipe's collector.frames_per_batch "
                     f"({frames_per_batch})")
    device = torch.device(args.device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else cpu_model()
    print(f"# {name}, {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"{process_settings()}")
    first_peak = matmul_rate(2048, 2048, 2048, torch.float32, device)
    rows = [("fp32 matrix product 2048 x 2048 x 2048, at the start", None, first_peak, None)]
    rows.append(("fp32 matrix product [1088, 64] @ [64, 192] (the GRU at minibatch 64)", None,
                 matmul_rate(1088, 64, 192, torch.float32, device), None))
    if native_bf16(device):
        rows.append(("bf16 matrix product 2048 x 2048 x 2048", None,
                     matmul_rate(2048, 2048, 2048, torch.bfloat16, device), None))
    layer = ggnn_layer(device)
    flops = counted_flops(layer)
    rows.append(("(a) GGNN propagation layer, 4 steps, batch 64 x 17 nodes, forward + backward", flops,
                 flops / timed(layer, device=device), None))
    for compile in [False] + ([] if args.no_compile else [True]):
        mode = "compiled" if compile else "eager"
        for minibatch_size in args.minibatch:
            step, flop_fn, size = ppo_minibatch(device, compile, minibatch_size)
            flops = counted_flops(flop_fn)
            seconds = timed(step, device=device)
            rows.append((f"(b) PPO minibatch of {size} (`optim.minibatch_size={size}`, the recipe's other defaults), "
                         f"{mode} (ms per minibatch; "
                         f"{seconds / size * 1e6:.0f} us per sample)", flops, flops / seconds, seconds * 1e3))
        if args.no_td3:
            continue
        critic_step, actor_step, critic_flop_fn, actor_flop_fn = td3_update(device, compile)
        flops = counted_flops(critic_flop_fn) + counted_flops(actor_flop_fn) / 2
        seconds = timed(critic_step, device=device) + timed(actor_step, device=device) / 2
        rows.append((f"(c) TD3-style update, batch 256, GGNN actor + 2 GGNN Q, {mode} (updates/s)", flops,
                     flops / seconds, 1 / seconds))
    # Measured again at the end: a first-timed product once came out a third low (124 against 171 to
    # 189 GFLOP/s in later runs); the machine's rate is the higher of the two.
    last_peak = matmul_rate(2048, 2048, 2048, torch.float32, device)
    rows.insert(1, ("fp32 matrix product 2048 x 2048 x 2048, at the end", None, last_peak, None))
    peak = max(first_peak, last_peak)
    print("| what | MFLOP per call (matmuls) | GFLOP/s | share of the fp32 2048 rate (the higher) | ms or updates/s |")
    print("|---|---|---|---|---|")
    for what, flops, rate, extra in rows:
        print(f"| {what} | {'' if flops is None else f'{flops / 1e6:.1f}'} | {rate / 1e9:.1f} | "
              f"{rate / peak:.0%} | {'' if extra is None else f'{extra:.1f}'} |")


if __name__ == "__main__":
    main()
