"""PPO with a gated graph network (GGNN) or MLP policy on NerveNet's Centipede-N.

Reproduces Rusinov's experiment 1 (GGNN and MLP policies on Centipede-6; docs/results.md, "PPO on
Centipede-6: GGNN and MLP") and trains the sources of the transfer experiments (any size, disabled
legs, or several robots at once; docs/results.md, "Transfer to other Centipedes"). Every key of `Config` is a `key=value` override;
`--help` lists them with their defaults:

    python recipes/ppo_centipede.py                          # GGNN (MLP critic, as NerveNet), Centipede-6, 1M frames
    python recipes/ppo_centipede.py model=mlp seed=1
    python recipes/ppo_centipede.py env.legs=8 env.disabled=true collector.total_frames=2000000
    python recipes/ppo_centipede.py env.legs=[4,6,8]         # one policy on three sizes at once
    python recipes/ppo_centipede.py resume=runs/mine         # continue a stopped run exactly
    python recipes/ppo_centipede.py collector.workers=2      # 2 collector processes (docs/scaling.md)

The loop in `main` is PPO as NerveNet and TorchRL's sota-implementations run it: collect a batch,
GAE once on it, epochs of minibatch steps until an epoch's approximate KL passes the target; then
log, evaluate (every eval.interval frames; best.pt keeps the best policy) and checkpoint (every
logger.checkpoint_interval frames, atomically). SIGINT or SIGTERM stop it after the batch in
progress, with a checkpoint, and exit with 130 or 143. The run folder (logger.dir; default
runs/ppo_centipede/<model>-<critic>-critic-<robot>-s<seed>) gets TorchRL logger scalars,
checkpoint.pt, best.pt, reward_curve.png and summary.json (the final and the best policy on the
same eval.final_episodes episodes); gnnpolicy.load_run(run_dir) loads it back. resume=RUN goes on
exactly (with collector.workers=1); with a larger collector.total_frames the learning rate goes on
from its value then and decays to 0 at the new total (optim.lr=X sets it).
"""

from __future__ import annotations

from gnnpolicy.process import set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import sys
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import StepCounter
from torchrl.objectives.value import GAE

from gnnpolicy.losses import clip_ppo_loss
from gnnpolicy.training import agent_spec, build_agent, build_env, load_source_weights
from gnnpolicy.training.collectors import make_collector
from gnnpolicy.training.config import EvalConfig, LoggerConfig, PPOLossConfig, parse_overrides
from gnnpolicy.training.finish import finish_run
from gnnpolicy.training.guard import check_finite
from gnnpolicy.training.gradient_step import GradientStep
from gnnpolicy.training.precision import autocast_dtype
from gnnpolicy.training.hooks import BestPolicy, Checkpointer, CollectorState, EnvState, EpisodeLog, Evaluation, FrameRate, RNGState
from gnnpolicy.training.logger import log_scalars, make_logger
from gnnpolicy.training.ppo import first_losses, lr_schedule, PPOIteration, PPOParts, explained_variance, minibatch_entries
from gnnpolicy.training.ppo_config import PPO_RESUME_KEYS, ppo_agent_spec, prepare_ppo_config, robot, run_folder_name
from gnnpolicy.training import seeds
from gnnpolicy.training.run import RunStart, TrainingLoop, run_command, start_run


# ----------------------------------------------------------------------------- config
@dataclass
class EnvConfig:
    legs: Any = 6  # number of legs, any integer >= 4; or a list ([4,6,8]): one GGNN policy on all of them at once
    disabled: Any = False  # CpCentipede: the two back legs' motors removed (with a list of legs: a bool, or one per robot)
    num_envs: int = 32  # robots stepped together (collector.frames_per_batch / num_envs steps each per batch)
    normalize: Optional[str] = None  # observation normalisation: element | node_type | none | null (null: element for one robot, node_type for several)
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
    backend: str = "local"  # local (this machine) | distributed (TorchRL DistributedCollector, torch.distributed) | ray (TorchRL RayCollector; pip install ray): docs/scaling.md
    launcher: str = "mp"  # backend=distributed: mp (worker processes on this machine) | submitit (SLURM jobs; pip install submitit)
    slurm_partition: str = "train"  # launcher=submitit: the workers' SLURM partition
    slurm_timeout_min: int = 240  # launcher=submitit: the workers' SLURM time limit, minutes (TorchRL's default, 10, ends a run early)
    ray_address: Optional[str] = None  # backend=ray: null starts Ray on this machine; auto (or host:port) joins a cluster started with `ray start` (docs/scaling.md)


@dataclass
class LossConfig(PPOLossConfig):  # gamma, gae_lambda, clip_epsilon, critic_coeff, entropy_coeff
    reward_scale: float = 0.1  # rewards times this for the critic and GAE, logged returns unscaled


@dataclass
class OptimConfig:
    lr: float = 3e-4  # Adam learning rate (decayed linearly to 0 when anneal_lr)
    anneal_lr: bool = True  # linear decay of the learning rate over collector.total_frames
    max_grad_norm: float = 5.0  # gradient norm clip
    epochs: int = 4  # epochs per iteration (NerveNet: 10)
    minibatch_size: int = 64  # samples per gradient step
    target_kl: float = 0.01  # stop an iteration's epochs when the approx. KL passes it; 0: off
    critic_warmup_frames: int = 0  # frames at the start whose updates train the critic alone (the actor held), whole batches (a multiple of collector.frames_per_batch): fine-tuning a transferred policy with a fresh critic (init=)
    compile: Optional[bool] = None  # torch.compile the loss forward and backward: true | false | null (null: when the actor or critic is a GGNN; docs/scaling.md)
    precision: str = "fp32"  # the loss forward's arithmetic: fp32 | bf16 (mixed, autocast) | auto (bf16 where the CPU or GPU computes it natively)


@dataclass
class Config:
    model: str = "ggnn"  # the policy: ggnn | mlp
    critic: Optional[str] = None  # the value network: mlp | ggnn | null (null: mlp, NerveNet's default, for one robot; ggnn for several)
    seed: int = 0  # seeds torch, numpy and the envs
    device: str = "auto"  # where the networks run: auto (cuda when present) | cpu | cuda
    resume: str = ""  # a run folder (or checkpoint file) to continue
    init: str = ""  # start from a trained PPO run (folder: its checkpoint.pt; or a file, e.g. best.pt), moved to env's robot: transfer fine-tuning
    init_critic: str = "fresh"  # with init, an MLP critic for another robot: fresh (untrained; fine-tuned better, docs/transfer.md) | mlpaa (NerveNet's rule)
    env: EnvConfig = field(default_factory=EnvConfig)
    ggnn: GGNNConfig = field(default_factory=GGNNConfig)
    mlp: MLPConfig = field(default_factory=MLPConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)


def build(cfg, device: torch.device) -> PPOParts:
    """The envs, the actor and critic (a fine-tuned run's moved from its source), the PPO loss,
    GAE, Adam, the gradient steps and the minibatch buffer."""
    spec = ppo_agent_spec(cfg)
    env, actor, critic = build_agent(spec, num_envs=cfg.env.num_envs, seed=cfg.seed)
    env.append_transform(StepCounter())  # episode lengths for the logs
    eval_env = build_env(spec, num_envs=cfg.env.eval_envs, seed=cfg.seed + seeds.EVAL)
    if eval_env.normalizer is not None:
        eval_env.normalizer.freeze()
    if cfg.init and not cfg.resume:  # transfer fine-tuning: the trained networks, moved to this robot
        load_source_weights(cfg.init, env, actor, critic, critic_rule=cfg.init_critic)
    actor, critic = actor.to(device), critic.to(device)
    loss_module = clip_ppo_loss(actor, critic, clip_epsilon=cfg.loss.clip_epsilon, entropy_coeff=cfg.loss.entropy_coeff,
                                critic_coeff=cfg.loss.critic_coeff)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=cfg.optim.lr, eps=1e-5, fused=True)
    # compiled by default where a network is a GGNN (its many small kernels fuse)
    compile = cfg.optim.compile if cfg.optim.compile is not None else "ggnn" in (cfg.model, cfg.critic)
    precision = autocast_dtype(cfg.optim.precision, device)
    update = GradientStep(loss_module, optimizer, ["loss_objective", "loss_critic"], ["kl_approx", "clip_fraction"],
                          optional_keys=["loss_entropy"], max_grad_norm=cfg.optim.max_grad_norm, compile=compile,
                          autocast_dtype=precision)
    # the critic's loss alone, for a warm-up of a fresh critic; the actor's loss is only reported
    critic_update = GradientStep(loss_module, optimizer, ["loss_critic"], ["loss_objective", "kl_approx", "clip_fraction"],
                                 max_grad_norm=cfg.optim.max_grad_norm, compile=compile, params=list(critic.parameters()),
                                 autocast_dtype=precision) if cfg.optim.critic_warmup_frames else None
    return PPOParts(env, eval_env, actor, critic, loss_module,
                    GAE(gamma=cfg.loss.gamma, lmbda=cfg.loss.gae_lambda, value_network=critic, average_gae=False),
                    optimizer, update, critic_update,
                    ReplayBuffer(storage=LazyTensorStorage(cfg.collector.frames_per_batch, device=device),
                                 sampler=SamplerWithoutReplacement(), batch_size=cfg.optim.minibatch_size),
                    robot(cfg)[2], spec)


def config(argv) -> DictConfig:
    """The config with ``argv``'s overrides, checked, with the defaults that depend on other keys filled in."""
    return prepare_ppo_config(parse_overrides(Config, argv), list(argv))


def start(argv) -> RunStart:
    """The config with ``argv``'s overrides, checked, and the run folder and checkpoint (nothing written yet)."""
    return start_run(Config, argv, algorithm="ppo", resume_keys=PPO_RESUME_KEYS, prepare=prepare_ppo_config,
                     agent=ppo_agent_spec, run_dir=run_folder_name,
                     check_checkpoint=lambda cfg, checkpoint: lr_schedule(cfg, checkpoint, argv))


def main(argv=None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    run = start(argv)
    cfg, frames, total_frames = run.cfg, run.frames, run.cfg.collector.total_frames
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)

    # ------------------------------------------------- envs, networks, loss, collector, buffer
    parts = build(cfg, run.device)
    env, actor, critic, optimizer, buffer = parts.env, parts.actor, parts.critic, parts.optimizer, parts.buffer
    # With one process a resumed run goes on exactly (physics, episodes in progress); with workers
    # their envs start new episodes, and the statistics, networks and schedules go on.
    exact = cfg.collector.workers == 1 and cfg.collector.backend == "local"
    if run.checkpoint is not None and not exact and env.normalizer is not None:  # before the workers start
        env.normalizer.load_state_dict(run.checkpoint["normalizer"])
    collector = make_collector(  # (a run resumed at its end only finishes: the collector is never iterated)
        env, actor, frames_per_batch=cfg.collector.frames_per_batch,
        total_frames=max(total_frames - frames, cfg.collector.frames_per_batch), workers=cfg.collector.workers,
        seed=cfg.seed + frames, spec=parts.spec, append=[StepCounter], device=run.device,
        backend=cfg.collector.backend, launcher=cfg.collector.launcher, ray_address=cfg.collector.ray_address or None,
        slurm_kwargs={"slurm_partition": cfg.collector.slurm_partition, "timeout_min": cfg.collector.slurm_timeout_min},
    )
    schedule = lr_schedule(cfg, run.checkpoint, argv)

    # --------------------------------------- logger, evaluation with best.pt, checkpoints
    logger = make_logger(cfg.logger.backend, run.dir, resumed_at=None if run.checkpoint is None else frames,
                         video=cfg.eval.video)

    # the run's first losses (a resumed run's are its first process's, kept in its checkpoints)
    losses = None if run.checkpoint is None else run.checkpoint.get("first_losses")

    def constants() -> dict:
        return {"config": OmegaConf.to_container(cfg), "agent": agent_spec(env, actor, critic), "first_losses": losses,
                "lr_schedule": schedule.state(), "frames": frames,
                **({} if env.normalizer is not None else {"normalizer": {}}),
                **({} if exact else {"env_state": None, "collector_state": None})}

    statistics = None if env.normalizer is None else env.normalizer.state_dict
    best = BestPolicy(run.dir / "best.pt", {"actor": actor, "critic": critic}, constants)
    evaluation = Evaluation(parts.eval_env, actor, interval=cfg.eval.interval, max_steps=cfg.eval.max_steps,
                            statistics=statistics, best=best, stop_at=total_frames)
    episodes, rate = EpisodeLog(), FrameRate()
    checkpointer = Checkpointer(run.dir / "checkpoint.pt", cfg.logger.checkpoint_interval, {
        "actor": actor, "critic": critic, "optimizer": optimizer,
        **({"normalizer": env.normalizer} if env.normalizer is not None else {}),
        "sampler": buffer.sampler, "evaluation": evaluation, "episodes": episodes, "rng": RNGState(),
        **({"env_state": EnvState(env), "collector_state": CollectorState(collector)} if exact else {}),
    }, constants)
    if run.checkpoint is not None:  # after the collector's first reset: the saved state replaces it
        checkpointer.restore(run.checkpoint, optional=("env_state", "collector_state"))
        collector.update_policy_weights_()  # workers hold copies of the policy

    # --------------------------------------------------------------------- training
    minibatches = cfg.collector.frames_per_batch // cfg.optim.minibatch_size
    loop = TrainingLoop(collector, evaluation=evaluation, checkpointer=checkpointer, logger=logger,
                        frames=frames, total_frames=total_frames, closing=(env, parts.eval_env))
    rate.begin(frames)
    with loop:
        for batch in loop.batches():
            if cfg.optim.anneal_lr:  # the rate for this batch, from the frames before it
                schedule.apply(optimizer, frames)
            frames += batch.numel()
            # GAE once per batch, on rewards scaled for the critic (the logged returns stay unscaled)
            with torch.no_grad():
                batch["next", "reward"] = batch["next", "reward"] * cfg.loss.reward_scale
                parts.advantage(batch)
            buffer.extend(minibatch_entries(batch, parts.loss_module).reshape(-1))
            log_scalars(logger, episodes.log(batch, frames), frames)
            # epochs of minibatch steps, until an epoch's mean approximate KL passes the target
            step = parts.critic_update if frames <= cfg.optim.critic_warmup_frames else parts.update
            iteration = PPOIteration(cfg.optim.target_kl)
            for _ in range(cfg.optim.epochs):
                for _ in range(minibatches):
                    iteration.add(step(buffer.sample()))
                if iteration.end_epoch():
                    break
            scalars = iteration.scalars()
            check_finite(scalars, frames=frames, parameters={"actor": actor, "critic": critic})  # before any writing
            losses = first_losses(losses, scalars)
            log_scalars(logger, {**scalars, "train/lr": optimizer.param_groups[0]["lr"],
                                 "train/explained_variance": explained_variance(batch), "train/fps": rate.rate(frames),
                                 **({"train/action_scale": batch["scale"].mean().item()} if "scale" in batch.keys() else {})},
                        frames)
            if loop.end_of_batch(frames):  # weights, evaluation, checkpoint; a signal stops after this batch
                break
        stopped = loop.stopped_summary(run.dir)  # a signal stopped it: the command that continues it
        if stopped:
            return stopped

        # ---------------------------------------------- final evaluation, summary, figure
        return finish_run(
            run_dir=run.dir, spec=parts.spec, evaluation=evaluation, episodes=episodes, best=best, checkpointer=checkpointer,
            logger=logger, frames=frames, fps=rate.rate(frames), seed=cfg.seed, final_episodes=cfg.eval.final_episodes,
            video=cfg.eval.video, title=f"PPO {cfg.model} on {parts.robot}", build_env=build_env,
            summary={"eval_episodes_during_training": cfg.env.eval_envs, "model": cfg.model, "critic": cfg.critic,
                     "robot": parts.robot, "env": env.env_id, "env_kwargs": parts.spec["env_kwargs"], "seed": cfg.seed,
                     "device": str(run.device),
                     "precision": "bf16" if parts.update.autocast_dtype is not None else "fp32", "first_losses": losses},
        )


if __name__ == "__main__":
    sys.exit(run_command(main))
