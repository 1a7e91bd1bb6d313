"""PPO with a gated graph network (GGNN) or MLP policy on NerveNet's Centipede-N.

The first seed's experiments 1 and 2: train on Centipede-6 (or -8, or a disabled one), then
evaluate deterministically. Every key of `Config` below is a `key=value` override:

    python recipes/ppo_centipede.py                                   # GGNN, Centipede-6, 1M frames
                                                                      # (MLP critic, as NerveNet)
    python recipes/ppo_centipede.py model=mlp seed=1
    python recipes/ppo_centipede.py critic=ggnn ggnn.critic_steps=4   # a GGNN value network
    python recipes/ppo_centipede.py env.legs=8 env.disabled=true collector.total_frames=2000000
    python recipes/ppo_centipede.py logger.dir=runs/mine logger.backend=tensorboard
    python recipes/ppo_centipede.py resume=runs/mine                  # continue from its checkpoint

Writes into logger.dir: TorchRL logger scalars (CSV by default), checkpoint.pt (atomic, every
logger.checkpoint_interval frames), reward_curve.png and summary.json.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: see gnnpolicy/__init__.py

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
import tqdm  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement  # noqa: E402
from torchrl.objectives import ClipPPOLoss  # noqa: E402
from torchrl.objectives.value import GAE  # noqa: E402
from torchrl.record.loggers import get_logger  # noqa: E402

import gnnpolicy  # noqa: E402
from gnnpolicy.modules import MODELS, make_actor_critic  # noqa: E402
from gnnpolicy.transforms import NORM_MODES  # noqa: E402
from gnnpolicy.utils import (  # noqa: E402
    drop_scalars_after,
    evaluate,
    load_checkpoint,
    parse_overrides,
    plot_reward_curves,
    rng_state,
    save_checkpoint,
    set_rng_state,
)


# ----------------------------------------------------------------------------- config
@dataclass
class EnvConfig:
    legs: int = 6
    disabled: bool = False  # CpCentipede: the two back legs' motors removed
    num_envs: int = 32  # 64 steps each per batch; trains faster than 16 (docs/results.md)
    normalize: str = "element"  # element | node_type
    eval_envs: int = 5  # one deterministic episode each


@dataclass
class GGNNConfig:
    hidden: int = 64
    num_steps: int = 4  # the actor's propagation steps (NerveNet: 4)
    critic_steps: int = 2  # propagation steps of a GGNN critic (critic=ggnn)


@dataclass
class CollectorConfig:
    total_frames: int = 1_000_000
    frames_per_batch: int = 2048  # NerveNet: 2050 steps per batch


@dataclass
class LossConfig:
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    critic_coeff: float = 0.5
    entropy_coeff: float = 0.0


@dataclass
class OptimConfig:
    lr: float = 3e-4  # linearly decayed to 0
    anneal_lr: bool = True
    max_grad_norm: float = 5.0
    epochs: int = 4  # NerveNet: 10; 4 (the second seed's) trained 2.2x faster here: docs/results.md
    minibatch_size: int = 64
    target_kl: float = 0.01  # stop the epochs of an iteration when the approx. KL passes it; 0: off


@dataclass
class EvalConfig:
    interval: int = 100_000  # frames
    max_steps: int = 1000


@dataclass
class LoggerConfig:
    backend: str = "csv"  # csv | tensorboard | wandb
    dir: str = ""  # default: runs/ppo_centipede/<model>-<env>-s<seed>
    checkpoint_interval: int = 50_000  # frames


@dataclass
class Config:
    model: str = "ggnn"  # ggnn | mlp: the policy
    critic: str = "mlp"  # mlp | ggnn: the value network; NerveNet's default is an MLP (use_gnn_as_value=0)
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda
    resume: str = ""  # a run folder (or checkpoint file) to continue
    env: EnvConfig = field(default_factory=EnvConfig)
    ggnn: GGNNConfig = field(default_factory=GGNNConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)


def load_config(argv):
    cfg = parse_overrides(Config, argv)
    checkpoint = None
    if cfg.resume:
        checkpoint = load_checkpoint(cfg.resume)
        checkpoint["config"].setdefault("critic", checkpoint["config"]["model"])  # runs from before `critic`
        # The run goes on with its own config; overrides given now (e.g. more frames) win.
        cfg = parse_overrides(Config, [])
        cfg = OmegaConf.merge(cfg, checkpoint["config"], OmegaConf.from_dotlist(list(argv)))
    for key in ("model", "critic"):
        if cfg[key] not in MODELS:
            raise ValueError(f"{key}={cfg[key]!r} is not a model; allowed: {', '.join(MODELS)}")
    if cfg.env.normalize not in NORM_MODES:
        raise ValueError(f"env.normalize={cfg.env.normalize!r}; allowed: {', '.join(NORM_MODES)}")
    if cfg.collector.frames_per_batch % cfg.env.num_envs:
        raise ValueError("collector.frames_per_batch must be a multiple of env.num_envs")
    if cfg.collector.frames_per_batch % cfg.optim.minibatch_size:
        raise ValueError("collector.frames_per_batch must be a multiple of optim.minibatch_size")
    return cfg, checkpoint


def main(argv=None) -> dict:
    cfg, checkpoint = load_config(sys.argv[1:] if argv is None else argv)
    prefix = "CpCentipede" if cfg.env.disabled else "Centipede"
    env_id = f"gnnpolicy/{prefix}-{cfg.env.legs}-v0"
    env_name = env_id.split("/")[1]
    run_dir = Path(cfg.logger.dir or f"runs/ppo_centipede/{cfg.model}-{env_name}-s{cfg.seed}")
    if cfg.resume:
        run_dir = Path(cfg.resume) if Path(cfg.resume).is_dir() else Path(cfg.resume).parent
    run_dir.mkdir(parents=True, exist_ok=True)
    device = torch.device("cuda" if cfg.device == "auto" and torch.cuda.is_available() else
                          "cpu" if cfg.device == "auto" else cfg.device)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)

    # -------------------------------------------------------------------- envs, models
    env = gnnpolicy.make_env(env_id, cfg.env.num_envs, normalize=cfg.env.normalize, seed=cfg.seed)
    eval_env = gnnpolicy.make_env(env_id, cfg.env.eval_envs, normalize=cfg.env.normalize, seed=cfg.seed + 10_000)
    train_norm, eval_norm = env.transform[1], eval_env.transform[1].freeze()
    ggnn_kwargs = {"hidden": cfg.ggnn.hidden, "num_steps": cfg.ggnn.num_steps} if cfg.model == "ggnn" else {}
    actor, critic = make_actor_critic(cfg.model, env, critic=cfg.critic, critic_steps=cfg.ggnn.critic_steps,
                                      **ggnn_kwargs)
    actor, critic = actor.to(device), critic.to(device)

    advantage = GAE(gamma=cfg.loss.gamma, lmbda=cfg.loss.gae_lambda, value_network=critic, average_gae=False)
    loss_module = ClipPPOLoss(
        actor, critic, clip_epsilon=cfg.loss.clip_epsilon, entropy_coeff=cfg.loss.entropy_coeff,
        critic_coeff=cfg.loss.critic_coeff, loss_critic_type="l2", normalize_advantage=True,
    )
    # fused: one kernel for all parameters instead of a loop over them.
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=cfg.optim.lr, eps=1e-5, fused=True)
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(cfg.collector.frames_per_batch, device=device),
        sampler=SamplerWithoutReplacement(),
        batch_size=cfg.optim.minibatch_size,
    )

    frames, iteration, curve = 0, 0, []
    if checkpoint is not None:
        actor.load_state_dict(checkpoint["actor"])
        critic.load_state_dict(checkpoint["critic"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        train_norm.load_state_dict(checkpoint["normalizer"])
        set_rng_state(checkpoint["rng"])
        frames, iteration, curve = checkpoint["frames"], checkpoint["iteration"], checkpoint["curve"]
    total_frames = cfg.collector.total_frames
    if frames >= total_frames:
        raise ValueError(f"the run already has {frames} frames; pass collector.total_frames=N with N > {frames}")

    collector = Collector(
        env, actor, frames_per_batch=cfg.collector.frames_per_batch, total_frames=total_frames - frames,
        policy_device=device, storing_device=device, env_device="cpu",
        auto_register_policy_transforms=False,  # the GGNN's GRU runs within a step: no recurrent state
    )
    if checkpoint is not None and cfg.logger.backend == "csv":
        drop_scalars_after(run_dir / "logs", frames)  # rows logged after the checkpoint come again
    logger = get_logger(cfg.logger.backend, logger_name=str(run_dir), experiment_name="logs")

    def checkpoint_now():
        save_checkpoint({
            "config": OmegaConf.to_container(cfg), "actor": actor.state_dict(), "critic": critic.state_dict(),
            "optimizer": optimizer.state_dict(), "normalizer": train_norm.state_dict(), "rng": rng_state(),
            "frames": frames, "iteration": iteration, "curve": curve,
        }, run_dir / "checkpoint.pt")

    def run_eval():
        eval_norm.load_state_dict(train_norm.state_dict())
        returns = evaluate(eval_env, actor, max_steps=cfg.eval.max_steps)
        curve.append((frames, returns.mean().item(), returns.std().item()))
        logger.log_scalar("eval/return_mean", curve[-1][1], step=frames)
        logger.log_scalar("eval/return_std", curve[-1][2], step=frames)

    # ------------------------------------------------------------------------ training
    progress = tqdm.tqdm(total=total_frames, initial=frames, unit="frames", dynamic_ncols=True)
    start, start_frames = time.perf_counter(), frames
    next_eval = (frames // cfg.eval.interval + 1) * cfg.eval.interval
    next_checkpoint = frames + cfg.logger.checkpoint_interval
    last_return, first_losses = float("nan"), None
    for data in collector:
        frames += data.numel()
        iteration += 1
        done = data["next", "done"].squeeze(-1)
        if done.any():
            last_return = data["next", "episode_reward"][done].mean().item()
            logger.log_scalar("train/episode_reward", last_return, step=frames)

        if cfg.optim.anneal_lr:
            for group in optimizer.param_groups:
                group["lr"] = cfg.optim.lr * max(0.0, 1.0 - (frames - data.numel()) / total_frames)
        with torch.no_grad():
            advantage(data)  # once per iteration, as in NerveNet and SB3
        buffer.extend(data.reshape(-1))
        epochs_run, stats = 0, []
        for _ in range(cfg.optim.epochs):
            epoch_kl = []
            for batch in buffer:
                out = loss_module(batch)
                loss = out["loss_objective"] + out["loss_critic"] + out.get("loss_entropy", 0.0)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(loss_module.parameters(), cfg.optim.max_grad_norm)
                optimizer.step()
                epoch_kl.append(out["kl_approx"].detach())
                stats.append(torch.stack([out["loss_objective"].detach(), out["loss_critic"].detach(),
                                          out["clip_fraction"].detach(), grad_norm.detach()]))
            epochs_run += 1
            if cfg.optim.target_kl and torch.stack(epoch_kl).mean() > cfg.optim.target_kl:
                break
        collector.update_policy_weights_()

        loss_objective, loss_critic, clip_fraction, grad_norm = torch.stack(stats).mean(0).tolist()
        fps = (frames - start_frames) / (time.perf_counter() - start)
        for name, value in [("train/loss_objective", loss_objective), ("train/loss_critic", loss_critic),
                            ("train/clip_fraction", clip_fraction), ("train/grad_norm", grad_norm),
                            ("train/kl_approx", torch.stack(epoch_kl).mean().item()),
                            ("train/epochs", epochs_run), ("train/lr", optimizer.param_groups[0]["lr"]),
                            ("train/fps", fps)]:
            logger.log_scalar(name, value, step=frames)
        if first_losses is None:
            first_losses = [loss_objective, loss_critic]
            print(f"first losses: objective {loss_objective:.6f} critic {loss_critic:.6f}", flush=True)
        if frames >= next_eval:
            run_eval()
            next_eval += cfg.eval.interval
        if frames >= next_checkpoint:
            checkpoint_now()
            next_checkpoint += cfg.logger.checkpoint_interval
        progress.update(data.numel())
        progress.set_postfix(fps=f"{fps:.0f}", ret=f"{last_return:.1f}",
                             eval=f"{curve[-1][1]:.1f}" if curve else "-")
    progress.close()
    collector.shutdown()

    # ---------------------------------------------------------------------- final eval
    if not curve or curve[-1][0] != frames:
        run_eval()
    checkpoint_now()
    plot_reward_curves({f"{cfg.model} (eval, deterministic)": curve}, run_dir / "reward_curve.png",
                       title=f"PPO {cfg.model} on {env_name}")
    summary = {
        "eval_return_mean": curve[-1][1], "eval_return_std": curve[-1][2], "eval_episodes": cfg.env.eval_envs,
        "frames": frames, "fps": fps, "model": cfg.model, "critic": cfg.critic, "env": env_id, "seed": cfg.seed,
        "device": str(device), "first_losses": first_losses, "curve": curve,
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps({k: v for k, v in summary.items() if k != "curve"}), flush=True)
    env.close()
    eval_env.close()
    return summary


if __name__ == "__main__":
    main()
