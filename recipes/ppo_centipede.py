"""PPO with a gated graph network (GGNN) or MLP policy on NerveNet's Centipede-N.

Rusinov's experiments 1 and 2 ("Generalization performance of GNNs for Reinforcement Learning
in Robotics"): train on Centipede-6 (or -8, any size, or one with its back legs disabled), then
evaluate deterministically. Every key of `Config` below is a `key=value` override; `--help`
lists them with their defaults:

    python recipes/ppo_centipede.py                                   # GGNN, Centipede-6, 1M frames
                                                                      # (MLP critic, as NerveNet)
    python recipes/ppo_centipede.py model=mlp seed=1
    python recipes/ppo_centipede.py critic=ggnn ggnn.critic_steps=4   # a GGNN value network
    python recipes/ppo_centipede.py env.legs=8 env.disabled=true collector.total_frames=2000000
    python recipes/ppo_centipede.py policy.distribution=tanh_normal   # every sample inside the bounds
    python recipes/ppo_centipede.py logger.dir=runs/mine logger.backend=tensorboard
    python recipes/ppo_centipede.py resume=runs/mine                  # continue from its checkpoint
    python recipes/ppo_centipede.py collector.workers=2               # 2 collector processes (docs/scaling.md)

Writes into the run folder (logger.dir; default runs/ppo_centipede/<model>-<critic>-critic-
<robot>-s<seed>): TorchRL logger scalars (CSV by default), checkpoint.pt (atomic, every
logger.checkpoint_interval frames), best.pt (the best evaluated policy: the best of the
evaluations during training, evaluated again at the end beside the final policy on the same
eval.final_episodes episodes, and replaced by the final policy when that scores higher; load
either file with gnnpolicy.load_run(run_dir, checkpoint="best.pt")), reward_curve.png and
summary.json (the final and the best policy's evaluations on those episodes).

Resuming (resume=RUN) continues exactly where the checkpoint was taken: the envs' physics and
generators, the episodes in progress and the learning rate schedule are restored, so a run killed
and resumed with the same config logs the same losses as one never stopped (with
collector.workers=1; with workers the robots start new episodes, docs/scaling.md). With a larger
collector.total_frames the learning rate goes on from its value at the checkpoint and decays
linearly to 0 at the new total (it never jumps back up); optim.lr=X sets the rate to go on from.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: see gnnpolicy/__init__.py

import copy  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from typing import Optional  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
import tqdm  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement  # noqa: E402
from torchrl.envs import StepCounter  # noqa: E402
from torchrl.objectives import ClipPPOLoss  # noqa: E402
from torchrl.objectives.value import GAE  # noqa: E402
from torchrl.record.loggers import get_logger  # noqa: E402

from gnnpolicy.collectors import make_collector  # noqa: E402
from gnnpolicy.envs import CP_DISABLED_LEGS  # noqa: E402
from gnnpolicy.envs.centipede_xml import check_num_legs  # noqa: E402
from gnnpolicy.modules import ACTION_DISTRIBUTIONS, MODELS  # noqa: E402
from gnnpolicy.runs import (  # noqa: E402
    agent_spec,
    build_agent,
    build_env,
    collector_state,
    env_state,
    load_collector_state,
    load_env_state,
    to_plain,
)
from gnnpolicy.transforms import NORM_MODES  # noqa: E402
from gnnpolicy.utils import (  # noqa: E402
    check_logger,
    drop_scalars_after,
    GradientStep,
    evaluate,
    load_checkpoint,
    new_run_dir,
    parse_overrides,
    plot_reward_curves,
    resolve_device,
    resumed_run_dir,
    rng_state,
    save_checkpoint,
    set_rng_state,
)


# ----------------------------------------------------------------------------- config
@dataclass
class EnvConfig:
    legs: int = 6  # number of legs, any integer >= 4
    disabled: bool = False  # CpCentipede: the two back legs' motors removed
    num_envs: int = 32  # robots stepped together; 64 steps each per batch (docs/results.md)
    normalize: str = "element"  # observation normalisation: element | node_type
    eval_envs: int = 5  # episodes of each evaluation during training (one deterministic episode per env)


@dataclass
class GGNNConfig:
    hidden_size: int = 64  # GGNN node state size, of the actor and of a GGNN critic
    num_steps: int = 4  # the actor's propagation steps (NerveNet: 4)
    critic_steps: int = 2  # propagation steps of a GGNN critic (critic=ggnn)


@dataclass
class MLPConfig:
    hidden_sizes: list[int] = field(default_factory=lambda: [64, 64])  # MLP actor's and MLP critic's layers


@dataclass
class PolicyConfig:
    distribution: str = "normal"  # normal (mean inside the bounds) | tanh_normal (samples too)
    init_log_std: float = 0.0  # initial log-std; normal: 0 is a std of half the action range


@dataclass
class CollectorConfig:
    total_frames: int = 1_000_000  # environment frames to train on
    frames_per_batch: int = 2048  # frames per PPO iteration (NerveNet: 2050)
    workers: int = 1  # collector processes (TorchRL MultiSyncCollector), each stepping env.num_envs / workers robots


@dataclass
class LossConfig:
    gamma: float = 0.99  # discount
    gae_lambda: float = 0.95  # GAE lambda
    clip_epsilon: float = 0.2  # PPO clip range
    critic_coeff: float = 0.5  # weight of the value loss
    entropy_coeff: float = 0.0  # weight of the entropy bonus


@dataclass
class OptimConfig:
    lr: float = 3e-4  # Adam learning rate (decayed linearly to 0 when anneal_lr)
    anneal_lr: bool = True  # linear decay of the learning rate over collector.total_frames
    max_grad_norm: float = 5.0  # gradient norm clip
    epochs: int = 4  # epochs per iteration (NerveNet: 10; 4 trained 2.2x faster here: docs/results.md)
    minibatch_size: int = 64  # samples per gradient step
    target_kl: float = 0.01  # stop an iteration's epochs when the approx. KL passes it; 0: off
    compile: Optional[bool] = None  # torch.compile the loss forward and backward: true | false | null (null: when the actor or critic is a GGNN; docs/results.md)


@dataclass
class EvalConfig:
    interval: int = 100_000  # frames between deterministic evaluations
    max_steps: int = 1000  # steps per evaluation episode
    final_episodes: int = 20  # episodes of the evaluation at the end of the run


@dataclass
class LoggerConfig:
    backend: str = "csv"  # csv | tensorboard | wandb
    dir: str = ""  # the run folder; default: runs/ppo_centipede/<model>-<critic>-critic-<robot>-s<seed>
    checkpoint_interval: int = 50_000  # frames between checkpoints (a kill loses at most this)


@dataclass
class Config:
    model: str = "ggnn"  # the policy: ggnn | mlp
    critic: str = "mlp"  # the value network: mlp | ggnn (NerveNet's default is an MLP, use_gnn_as_value=0)
    seed: int = 0  # seeds torch, numpy and the envs
    device: str = "auto"  # where the networks run: auto (cuda when present) | cpu | cuda
    resume: str = ""  # a run folder (or checkpoint file) to continue
    env: EnvConfig = field(default_factory=EnvConfig)
    ggnn: GGNNConfig = field(default_factory=GGNNConfig)
    mlp: MLPConfig = field(default_factory=MLPConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)


RESUME_KEYS = ("config", "agent", "actor", "critic", "optimizer", "normalizer", "rng", "env_state",
               "eval_env_state", "collector_state", "sampler", "lr_schedule", "frames", "iteration", "curve",
               "train_curve")


def robot(cfg) -> tuple[str, dict, str]:
    """The env id, its keyword arguments and the robot's name for ``cfg.env``."""
    kwargs = {"num_legs": check_num_legs(cfg.env.legs)}
    if cfg.env.disabled:
        kwargs["disabled_legs"] = CP_DISABLED_LEGS
    return "gnnpolicy/Centipede-v0", kwargs, f"{'Cp' if cfg.env.disabled else ''}Centipede-{cfg.env.legs}"


def load_config(argv):
    """The config, the checkpoint to resume (or None), the run folder and the device; every check
    runs here, before anything is written."""
    cfg = parse_overrides(Config, argv)
    checkpoint = None
    if cfg.resume:
        checkpoint = load_checkpoint(cfg.resume)
        missing = [key for key in RESUME_KEYS if key not in checkpoint]
        if "eval_return_mean" in checkpoint and "optimizer" not in checkpoint:
            raise ValueError(f"{cfg.resume} holds a policy (best.pt), not a training state: resume the run folder, "
                             "or load the policy with gnnpolicy.load_run(run_dir, checkpoint='best.pt')")
        if missing:
            raise ValueError(f"{cfg.resume} was written by an older version of this recipe (it has no {missing}) "
                             "and cannot be resumed; start a new run")
        # The run goes on with its own config; overrides given now (e.g. more frames) win.
        cfg = OmegaConf.merge(parse_overrides(Config, []), checkpoint["config"], OmegaConf.from_dotlist(list(argv)))
    for key in ("model", "critic"):
        if cfg[key] not in MODELS:
            raise ValueError(f"{key}={cfg[key]!r} is not a model; allowed: {', '.join(MODELS)}")
    checks = [
        (cfg.env.normalize in NORM_MODES, f"env.normalize={cfg.env.normalize!r}; allowed: {', '.join(NORM_MODES)}"),
        (cfg.policy.distribution in ACTION_DISTRIBUTIONS,
         f"policy.distribution={cfg.policy.distribution!r}; allowed: {', '.join(ACTION_DISTRIBUTIONS)}"),
        (min(cfg.env.num_envs, cfg.env.eval_envs, cfg.eval.final_episodes) >= 1,
         "env.num_envs, env.eval_envs and eval.final_episodes must be at least 1"),
        (cfg.collector.frames_per_batch % cfg.env.num_envs == 0,
         "collector.frames_per_batch must be a multiple of env.num_envs"),
        (cfg.collector.frames_per_batch % cfg.optim.minibatch_size == 0,
         "collector.frames_per_batch must be a multiple of optim.minibatch_size"),
        (cfg.collector.workers >= 1 and cfg.env.num_envs % cfg.collector.workers == 0,
         f"collector.workers={cfg.collector.workers}: must be at least 1 and divide env.num_envs ({cfg.env.num_envs})"),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(message)
    check_logger(cfg.logger.backend)
    device = resolve_device(cfg.device)
    _, _, robot_name = robot(cfg)
    if cfg.resume:
        run_dir = resumed_run_dir(cfg.resume)
        now, saved = to_plain(agent(cfg)), checkpoint["agent"]
        changed = [f"{key}: {saved.get(key)!r}, now {value!r}" for key, value in now.items()
                   if (value != saved.get(key) if not isinstance(value, dict) else
                       any(v != (saved.get(key) or {}).get(k) for k, v in value.items()))]
        if changed:
            raise ValueError("the run's robot and networks cannot change on resume: " + "; ".join(changed))
        if checkpoint["frames"] >= cfg.collector.total_frames:
            raise ValueError(f"the run already has {checkpoint['frames']} frames; pass collector.total_frames=N "
                             f"with N > {checkpoint['frames']}")
    else:
        run_dir = new_run_dir(cfg.logger.dir or f"runs/ppo_centipede/{cfg.model}-{cfg.critic}-critic-{robot_name}-s{cfg.seed}")
    return cfg, checkpoint, run_dir, device


def agent(cfg) -> dict:
    """The robot and networks of ``cfg``, as the agent spec that checkpoints keep (gnnpolicy.runs)."""
    env_id, env_kwargs, _ = robot(cfg)
    policy = {"distribution": cfg.policy.distribution, "init_log_std": cfg.policy.init_log_std}
    ggnn = {"hidden_size": cfg.ggnn.hidden_size}
    mlp = {"hidden_sizes": list(cfg.mlp.hidden_sizes)}
    return {
        "env_id": env_id, "env_kwargs": env_kwargs, "normalize": cfg.env.normalize, "model": cfg.model,
        "actor_kwargs": {**policy, **ggnn, "num_steps": cfg.ggnn.num_steps} if cfg.model == "ggnn" else {**policy, **mlp},
        "critic": cfg.critic,
        "critic_kwargs": {**ggnn, "num_steps": cfg.ggnn.critic_steps} if cfg.critic == "ggnn" else mlp,
    }


def build(cfg, device: torch.device) -> SimpleNamespace:
    """The run's parts: envs, actor and critic, GAE, the PPO loss, optimiser, gradient step and buffer."""
    spec = agent(cfg)
    env, actor, critic = build_agent(spec, num_envs=cfg.env.num_envs, seed=cfg.seed)
    env.append_transform(StepCounter())  # episode lengths for the logs
    eval_env = build_env(spec, num_envs=cfg.env.eval_envs, seed=cfg.seed + 10_000)
    eval_env.normalizer.freeze()
    actor, critic = actor.to(device), critic.to(device)
    loss_module = ClipPPOLoss(
        actor, critic, clip_epsilon=cfg.loss.clip_epsilon, entropy_bonus=cfg.loss.entropy_coeff > 0,
        entropy_coeff=cfg.loss.entropy_coeff, critic_coeff=cfg.loss.critic_coeff, loss_critic_type="l2",
        normalize_advantage=True,
    )
    # fused: one kernel for all parameters instead of a loop over them.
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=cfg.optim.lr, eps=1e-5, fused=True)
    update = GradientStep(loss_module, optimizer, ["loss_objective", "loss_critic"], ["kl_approx", "clip_fraction"],
                          optional_keys=["loss_entropy"], max_grad_norm=cfg.optim.max_grad_norm,
                          compile=compile_update(cfg))
    return SimpleNamespace(
        env=env, eval_env=eval_env, actor=actor, critic=critic, robot=robot(cfg)[2], spec=spec, loss_module=loss_module,
        advantage=GAE(gamma=cfg.loss.gamma, lmbda=cfg.loss.gae_lambda, value_network=critic, average_gae=False),
        optimizer=optimizer, update=update,
        buffer=ReplayBuffer(storage=LazyTensorStorage(cfg.collector.frames_per_batch, device=device),
                            sampler=SamplerWithoutReplacement(), batch_size=cfg.optim.minibatch_size),
    )


def compile_update(cfg) -> bool:
    """``optim.compile``, or by default whether a network is a GGNN: compiling paid for the GGNN's
    update and was not shown to pay for the MLP's (docs/results.md, "Update speed")."""
    return cfg.optim.compile if cfg.optim.compile is not None else "ggnn" in (cfg.model, cfg.critic)


def lr_schedule(cfg, checkpoint, argv) -> tuple[int, float, int]:
    """``(frames, lr, total)``: the rate decays linearly from ``lr`` at ``frames`` to 0 at ``total``.

    A resumed run keeps its schedule; one resumed with another total goes on from its rate at the
    checkpoint (or from ``optim.lr`` when given now), so the rate never jumps back up.
    """
    total = cfg.collector.total_frames
    if checkpoint is None:
        return 0, cfg.optim.lr, total
    start, lr, old_total = checkpoint["lr_schedule"]
    lr_given = any(arg.startswith("optim.lr=") for arg in argv)
    if total == old_total and not lr_given:
        return start, lr, total
    frames = checkpoint["frames"]
    lr_now = cfg.optim.lr if lr_given else lr * (old_total - frames) / (old_total - start)
    if cfg.optim.anneal_lr and lr_now <= 0:
        raise ValueError(f"the run's learning rate reached 0 at its {old_total} frames; pass optim.lr=X to "
                         "continue it from rate X")
    return frames, lr_now, total


def main(argv=None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    cfg, checkpoint, run_dir, device = load_config(argv)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)

    # ----------------------------------------------------------- envs, models, loss
    run = build(cfg, device)
    env, eval_env, actor, optimizer, buffer = run.env, run.eval_env, run.actor, run.optimizer, run.buffer
    total_frames = cfg.collector.total_frames
    frames = 0 if checkpoint is None else checkpoint["frames"]
    schedule = lr_schedule(cfg, checkpoint, argv)
    # With one process the run resumes exactly (physics, episodes in progress); with workers the
    # workers' envs start new episodes (seeded anew) and only the statistics, networks and schedules go on.
    exact = cfg.collector.workers == 1
    if checkpoint is not None and not exact:  # before the workers start: their first steps use them
        env.normalizer.load_state_dict(checkpoint["normalizer"])
    collector = make_collector(
        env, actor, frames_per_batch=cfg.collector.frames_per_batch, total_frames=total_frames - frames,
        workers=cfg.collector.workers, seed=cfg.seed + frames, spec=run.spec, append=[StepCounter], device=device,
    )
    # best: the best evaluated policy so far (frames, return mean and std, its state dicts), as in best.pt
    iteration, curve, train_curve, best = 0, [], [], {}

    def save_best():
        save_checkpoint({"config": OmegaConf.to_container(cfg), "agent": agent_spec(env, actor, run.critic),
                         "actor": best["actor"], "critic": best["critic"], "normalizer": best["normalizer"],
                         "frames": best["frames"], "eval_return_mean": best["return_mean"],
                         "eval_return_std": best["return_std"]}, run_dir / "best.pt")

    def remember_best(mean: float, std: float) -> None:
        best.update(frames=frames, return_mean=mean, return_std=std, actor=copy.deepcopy(actor.state_dict()),
                    critic=copy.deepcopy(run.critic.state_dict()), normalizer=copy.deepcopy(env.normalizer.state_dict()))
        save_best()
    if checkpoint is not None:  # after the collector's first reset: the saved state replaces it
        actor.load_state_dict(checkpoint["actor"])
        run.critic.load_state_dict(checkpoint["critic"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        if exact and checkpoint["env_state"] is not None:
            load_env_state(env, checkpoint["env_state"])
            load_collector_state(collector, checkpoint["collector_state"])
        elif exact:  # a run with workers resumed in one process
            env.normalizer.load_state_dict(checkpoint["normalizer"])
        load_env_state(eval_env, checkpoint["eval_env_state"])
        collector.update_policy_weights_()  # workers hold copies of the policy
        buffer.sampler.load_state_dict(checkpoint["sampler"])  # it draws the next permutation early
        set_rng_state(checkpoint["rng"])
        iteration, curve, train_curve = checkpoint["iteration"], checkpoint["curve"], checkpoint["train_curve"]
        best = checkpoint.get("best", {})
        if best:
            save_best()  # a best.pt written after the checkpoint belongs to the lost part of the run
        if cfg.logger.backend == "csv":
            drop_scalars_after(run_dir / "logs", frames)  # rows logged after the checkpoint come again
    run_dir.mkdir(parents=True, exist_ok=True)
    logger = get_logger(cfg.logger.backend, logger_name=str(run_dir), experiment_name="logs")

    def checkpoint_now():
        save_checkpoint({
            "config": OmegaConf.to_container(cfg), "agent": agent_spec(env, actor, run.critic),
            "actor": actor.state_dict(), "critic": run.critic.state_dict(), "optimizer": optimizer.state_dict(),
            "normalizer": env.normalizer.state_dict(), "rng": rng_state(), "env_state": env_state(env) if exact else None,
            "eval_env_state": env_state(eval_env), "collector_state": collector_state(collector) if exact else None,
            "sampler": buffer.sampler.state_dict(),
            "lr_schedule": list(schedule), "frames": frames, "iteration": iteration, "curve": curve,
            "train_curve": train_curve, "best": best,
        }, run_dir / "checkpoint.pt")

    def run_eval(on=None, policy=None, statistics=None):
        """Evaluate (by default the current policy, on eval_env); log and return (mean, std)."""
        on = eval_env if on is None else on
        on.normalizer.load_state_dict(env.normalizer.state_dict() if statistics is None else statistics)
        returns = evaluate(on, actor if policy is None else policy, max_steps=cfg.eval.max_steps)
        return returns.mean().item(), returns.std().item()

    def log_eval(mean: float, std: float) -> None:
        curve.append((frames, mean, std))
        logger.log_scalar("eval/return_mean", mean, step=frames)
        logger.log_scalar("eval/return_std", std, step=frames)

    # ------------------------------------------------------------------------ training
    progress = tqdm.tqdm(total=total_frames, initial=frames, unit="frames", dynamic_ncols=True)
    start, start_frames = time.perf_counter(), frames
    next_eval = (frames // cfg.eval.interval + 1) * cfg.eval.interval
    next_checkpoint = frames + cfg.logger.checkpoint_interval
    first_losses = None
    for data in collector:
        frames_before, frames = frames, frames + data.numel()
        iteration += 1
        done = data["next", "done"].squeeze(-1)
        if done.any():
            episode_returns = data["next", "episode_reward"][done]
            train_curve.append((frames, episode_returns.mean().item(), episode_returns.std(correction=0).item()))
            logger.log_scalar("train/episode_reward", train_curve[-1][1], step=frames)
            logger.log_scalar("train/episode_length", data["next", "step_count"][done].float().mean().item(), step=frames)
            # Falls: episodes that ended by termination, not at the time limit.
            logger.log_scalar("train/falls", data["next", "terminated"].squeeze(-1)[done].float().mean().item(), step=frames)

        if cfg.optim.anneal_lr:
            schedule_start, schedule_lr, schedule_total = schedule
            for group in optimizer.param_groups:
                group["lr"] = schedule_lr * max(0.0, (schedule_total - frames_before) / (schedule_total - schedule_start))
        with torch.no_grad():
            run.advantage(data)  # once per iteration, as in NerveNet and SB3
            target, value = data["value_target"], data["state_value"]
            explained_variance = (1 - (target - value).var() / target.var()).item()
            action_scale = data["scale"].mean().item()
        buffer.extend(data.reshape(-1))
        epochs_run, stats = 0, []
        for _ in range(cfg.optim.epochs):
            epoch_kl = []
            for batch in buffer:
                out = run.update(batch)
                epoch_kl.append(out["kl_approx"])
                stats.append(torch.stack([out["loss_objective"], out["loss_critic"], out["clip_fraction"],
                                          out["grad_norm"]]))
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
                            ("train/explained_variance", explained_variance), ("train/action_scale", action_scale),
                            ("train/fps", fps)]:
            logger.log_scalar(name, value, step=frames)
        if first_losses is None:
            first_losses = [loss_objective, loss_critic]
            print(f"first losses: objective {loss_objective:.6f} critic {loss_critic:.6f}", flush=True)
        if frames >= next_eval and frames < total_frames:  # the run's end has its own, longer evaluation
            mean, std = run_eval()
            log_eval(mean, std)
            if not best or mean > best["return_mean"]:
                remember_best(mean, std)
            next_eval += cfg.eval.interval
        if frames >= next_checkpoint:
            checkpoint_now()
            next_checkpoint += cfg.logger.checkpoint_interval
        progress.update(data.numel())
        progress.set_postfix(fps=f"{fps:.0f}", ret=f"{train_curve[-1][1]:.1f}" if train_curve else "-",
                             eval=f"{curve[-1][1]:.1f}" if curve else "-")
    progress.close()

    # ---------------------------------------------------------------------- final eval
    # The final policy and the best one, on the same eval.final_episodes episodes.
    final_env = build_env(run.spec, num_envs=cfg.eval.final_episodes, seed=cfg.seed + 20_000)
    final_env.normalizer.freeze()
    mean, std = run_eval(final_env)
    log_eval(mean, std)
    if best:
        best_actor = copy.deepcopy(actor)
        best_actor.load_state_dict(best["actor"])
        final_env.set_seed(cfg.seed + 20_000)
        best["return_mean"], best["return_std"] = run_eval(final_env, best_actor, best["normalizer"])
    if not best or mean >= best["return_mean"]:
        remember_best(mean, std)
    else:
        save_best()
    final_env.close()
    checkpoint_now()
    collector.shutdown()
    plot_reward_curves({"evaluation (deterministic)": curve, "training episodes": train_curve},
                       run_dir / "reward_curve.png", title=f"PPO {cfg.model} on {run.robot}", ylabel="return")
    summary = {
        "eval_return_mean": curve[-1][1], "eval_return_std": curve[-1][2], "eval_episodes": cfg.eval.final_episodes,
        "eval_episodes_during_training": cfg.env.eval_envs,
        "best_eval_return_mean": best["return_mean"], "best_eval_return_std": best["return_std"],
        "best_eval_frames": best["frames"],
        "frames": frames, "fps": fps, "model": cfg.model, "critic": cfg.critic, "robot": run.robot,
        "env": env.env_id, "env_kwargs": agent_spec(env, actor, run.critic)["env_kwargs"], "seed": cfg.seed,
        "device": str(device), "first_losses": first_losses, "curve": curve, "train_curve": train_curve,
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps({k: v for k, v in summary.items() if k not in ("curve", "train_curve")}), flush=True)
    env.close()
    eval_env.close()
    return summary


if __name__ == "__main__":
    main()
