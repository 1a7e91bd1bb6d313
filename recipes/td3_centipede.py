"""TD3 with a gated graph network (GGNN) or MLP actor and twin Q networks on NerveNet's Centipede-N.

Rusinov's experiment 4 ("Generalization performance of GNNs for Reinforcement Learning in
Robotics"): the first off-policy training of a recurrent GNN policy, after three changes: the
time limit is a truncation (targets bootstrap through it; TorchRL's TD3Loss stops only at
`terminated`), Adam at 3e-4, and an output stage of tanh times the motor bounds (`td3.output_stage`;
`td3.activation=relu` broke training in the report; docs/results.md, "TD3 on Centipede-6 and
Rusinov's ablation"). Every key of `Config` below is a
`key=value` override; `--help` lists them with their defaults:

    python recipes/td3_centipede.py                                      # GGNN, Centipede-6, 200k frames
    python recipes/td3_centipede.py model=mlp seed=1
    python recipes/td3_centipede.py critic=mlp                           # GGNN actor, twin MLP Q networks
    python recipes/td3_centipede.py optim.updates_per_frame=0.25         # 1 update per 4 frames
    python recipes/td3_centipede.py td3.output_stage=linear td3.activation=relu   # the ablations
    python recipes/td3_centipede.py critic=mlp td3.critic_layer_norm=true optim.actor_lr=1e-4   # remedies for a falling run
    python recipes/td3_centipede.py resume=runs/td3_centipede/ggnn-Centipede-6-s0

The loop in `main` is TD3 as Fujimoto's code runs it: a `Collector` acts with uniform random
actions for the first `collector.init_random_frames` frames, then with the actor and Gaussian
exploration noise (`AdditiveGaussianModule`); each batch goes into a replay buffer
(`TensorDictReplayBuffer`, optionally prioritised), and once it holds `init_random_frames`
transitions every batch is followed by `optim.updates_per_frame` updates per frame: a critic step
of `TD3Loss` (target-policy smoothing in units of the motors' half range; gnnpolicy's
`FirstCriticTD3Loss` runs the actor loss through the first Q network only), and every
`td3.policy_delay`-th an actor step and the `SoftUpdate` of the targets (`TD3Stepper`; each loss's
forward and backward compiled for the GGNN). Then it logs, evaluates and checkpoints as the PPO
recipe does. Observations are not normalised (as in Fujimoto's and the report's TD3 code): a
running normaliser would change the meaning of the observations already in the replay buffer.

Writes into the run folder (logger.dir; default runs/td3_centipede/<model>[-mlp-critic]-<robot>-s<seed>):
TorchRL logger scalars, checkpoint.pt (atomic, every logger.checkpoint_interval frames), best.pt,
reward_curve.png and summary.json, as the PPO recipe. Beside the losses the scalars hold what
shows why a run falls: after each batch the updates' mean Q estimate and TD target on the
sampled batches (q_value, target_value) and gradient norms (grad_norm_qvalue, grad_norm_actor);
at each evaluation the falls, the share of actions at their bounds (eval/action_saturation) and
the first Q network's estimate on the evaluation episodes beside the discounted return that
followed (eval/value_estimate, eval/discounted_return). Resuming (resume=RUN) restores the
networks, target networks, optimisers, the envs' physics and episodes in progress and the
generators; the replay buffer is not saved (at 1M transitions it would be gigabytes): the resumed
run refills it with `collector.init_random_frames` frames of the restored policy, with its
exploration noise, before the updates go on (those frames count towards the run's frames; a run
resumed inside its random phase finishes that phase with random actions).
"""

from __future__ import annotations

from gnnpolicy.process import set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import sys
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer, TensorDictReplayBuffer
from torchrl.envs import StepCounter
from torchrl.objectives import SoftUpdate

from gnnpolicy.losses import FirstCriticTD3Loss
from gnnpolicy.modules.deterministic import make_td3_actor_critic, td3_exploration, td3_noise
from gnnpolicy.training import agent_spec, build_env
from gnnpolicy.training.collectors import make_collector
from gnnpolicy.training.config import EvalConfig as SharedEvalConfig, LoggerConfig as SharedLoggerConfig, parse_overrides
from gnnpolicy.training.finish import finish_run
from gnnpolicy.training.guard import check_finite
from gnnpolicy.training.hooks import BestPolicy, Checkpointer, CollectorState, EnvState, EpisodeLog, Evaluation, FirstCritic, FrameRate, RNGState
from gnnpolicy.training.logger import log_scalars, make_logger
from gnnpolicy.training import seeds
from gnnpolicy.training.run import RunStart, TrainingLoop, run_command, start_run
from gnnpolicy.training.precision import autocast_dtype
from gnnpolicy.training.td3 import TD3Parts, TD3Stepper
from gnnpolicy.training.td3_config import TD3_RESUME_KEYS, check_td3_checkpoint, prepare_td3_config, td3_agent_spec, td3_robot, td3_run_folder_name


# ----------------------------------------------------------------------------- config
@dataclass
class EnvConfig:
    legs: int = 6  # number of legs, any integer >= 4
    disabled: bool = False  # CpCentipede: the two back legs' motors removed
    num_envs: int = 8  # robots stepped together
    eval_envs: int = 5  # episodes of each evaluation during training (one deterministic episode per env)


@dataclass
class GGNNConfig:
    hidden_size: int = 64  # GGNN node state size, of the actor and of the Q networks
    num_steps: int = 4  # the actor's propagation steps (NerveNet: 4)
    critic_steps: int = 2  # the GGNN Q networks' propagation steps


@dataclass
class MLPConfig:
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])  # MLP actor's and Q networks' layers (Fujimoto)


@dataclass
class TD3Config:
    output_stage: str = "tanh"  # tanh: tanh times the motor bounds (Rusinov) | linear: unbounded, clipped by the env
    activation: str = "tanh"  # hidden activation of the GGNNs and the MLP actor: tanh | relu
    policy_noise: float = 0.2  # target-policy smoothing noise, in units of the motors' half range
    noise_clip: float = 0.5  # its clip, in the same units
    exploration_noise: float = 0.1  # std of the collector's Gaussian action noise, in the same units
    policy_delay: int = 2  # critic steps per actor and target step
    tau: float = 0.005  # soft target update rate
    gamma: float = 0.99  # discount
    critic_layer_norm: bool = False  # a LayerNorm after each hidden layer of the MLP Q networks (critic=mlp or model=mlp)


@dataclass
class CollectorConfig:
    total_frames: int = 200_000  # environment frames to train on
    frames_per_batch: int = 1024  # frames collected between two rounds of updates
    init_random_frames: int = 10_000  # first frames with uniform random actions (Fujimoto on Ant: 1e4); also the refill on resume


@dataclass
class BufferConfig:
    size: int = 1_000_000  # replay buffer capacity (transitions; capped at collector.total_frames)
    batch_size: int = 256  # transitions per update
    prioritized: bool = False  # prioritised replay (TorchRL's PrioritizedSampler, alpha 0.6, beta 0.4)


@dataclass
class OptimConfig:
    lr: float = 3e-4  # Adam learning rate of the actor and the Q networks (Rusinov: 3e-4 for the GGNN)
    actor_lr: Optional[float] = None  # the actor's own rate; null: optim.lr
    updates_per_frame: float = 1.0  # updates per collected frame (Fujimoto: 1)
    compile: Optional[bool] = None  # torch.compile each loss's forward and backward: true | false | null (null: for the GGNN; docs/scaling.md)
    precision: str = "fp32"  # the loss forward's arithmetic: fp32 | bf16 (mixed, autocast) | auto (bf16 where the CPU or GPU computes it natively)


@dataclass
class EvalConfig(SharedEvalConfig):
    interval: int = 10_000  # frames between deterministic evaluations


@dataclass
class LoggerConfig(SharedLoggerConfig):
    checkpoint_interval: int = 10_000  # frames between checkpoints (a kill loses at most this)


@dataclass
class Config:
    model: str = "ggnn"  # the actor (and by default the Q networks): ggnn | mlp
    critic: Optional[str] = None  # the twin Q networks: ggnn | mlp (mlp.hidden_sizes over the flat observation) | null (null: as model)
    seed: int = 0  # seeds torch, numpy and the envs
    device: str = "auto"  # where the networks run: auto (cuda when present) | cpu | cuda
    resume: str = ""  # a run folder (or checkpoint file) to continue
    env: EnvConfig = field(default_factory=EnvConfig)
    ggnn: GGNNConfig = field(default_factory=GGNNConfig)
    mlp: MLPConfig = field(default_factory=MLPConfig)
    td3: TD3Config = field(default_factory=TD3Config)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    buffer: BufferConfig = field(default_factory=BufferConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)


def build(cfg, device: torch.device) -> TD3Parts:
    """The envs, the actor and twin Q networks, the exploration policy, the TD3 loss with its
    target updater and stepper, and the replay buffer."""
    spec = td3_agent_spec(cfg)
    env = build_env(spec, num_envs=cfg.env.num_envs, seed=cfg.seed)
    env.append_transform(StepCounter())  # episode lengths for the logs
    eval_env = build_env(spec, num_envs=cfg.env.eval_envs, seed=cfg.seed + seeds.EVAL)
    actor, qvalue = make_td3_actor_critic(cfg.model, env, **spec["actor_kwargs"])
    actor, qvalue = actor.to(device), qvalue.to(device)
    action_spec = env.action_spec_unbatched.to(device)
    loss = FirstCriticTD3Loss(actor, qvalue, action_spec=action_spec, num_qvalue_nets=2, loss_function="l2",
                              **td3_noise(action_spec, cfg.td3.policy_noise, cfg.td3.noise_clip))
    loss.make_value_estimator(gamma=cfg.td3.gamma)
    target_updater = SoftUpdate(loss, tau=cfg.td3.tau)
    stepper = TD3Stepper(
        torch.optim.Adam(loss.actor_network_params.values(True, True), lr=cfg.optim.actor_lr or cfg.optim.lr, fused=True),
        torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=cfg.optim.lr, fused=True),
        target_updater, policy_update_delay=cfg.td3.policy_delay,
        # compiled by default where a network is a GGNN (its many small kernels fuse)
        compile=cfg.optim.compile if cfg.optim.compile is not None else "ggnn" in (cfg.model, cfg.critic),
        autocast_dtype=autocast_dtype(cfg.optim.precision, device),
    )
    storage = LazyTensorStorage(min(cfg.buffer.size, cfg.collector.total_frames), device=device)
    if cfg.buffer.prioritized:
        buffer = TensorDictPrioritizedReplayBuffer(alpha=0.6, beta=0.4, storage=storage, batch_size=cfg.buffer.batch_size)
    else:
        buffer = TensorDictReplayBuffer(storage=storage, batch_size=cfg.buffer.batch_size)
    exploration = td3_exploration(actor, action_spec, cfg.td3.exploration_noise).to(device)
    return TD3Parts(env, eval_env, actor, qvalue, exploration, loss, target_updater, stepper, buffer, td3_robot(cfg)[2], spec)


def config(argv) -> DictConfig:
    """The config with ``argv``'s overrides, checked, with the defaults that depend on other keys filled in."""
    return prepare_td3_config(parse_overrides(Config, argv), list(argv))


def start(argv) -> RunStart:
    """The config with ``argv``'s overrides, checked, and the run folder and checkpoint (nothing written yet)."""
    return start_run(Config, argv, algorithm="td3", resume_keys=TD3_RESUME_KEYS, prepare=prepare_td3_config,
                     agent=td3_agent_spec, run_dir=td3_run_folder_name,
                     check_checkpoint=check_td3_checkpoint)


def main(argv=None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    run = start(argv)
    cfg, frames, total_frames = run.cfg, run.frames, run.cfg.collector.total_frames
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)

    # ------------------------------------------------- envs, networks, loss, collector, buffer
    parts = build(cfg, run.device)
    env, actor, buffer, stepper = parts.env, parts.actor, parts.buffer, parts.stepper
    # A run resumed inside its random phase finishes it; after it, the restored policy refills the buffer.
    random_frames = max(0, cfg.collector.init_random_frames - frames)
    collector = make_collector(env, parts.exploration, frames_per_batch=cfg.collector.frames_per_batch,
                               total_frames=max(total_frames - frames, cfg.collector.frames_per_batch),
                               seed=cfg.seed + frames, device=run.device, init_random_frames=random_frames)

    # --------------------------------------- logger, evaluation with best.pt, checkpoints
    logger = make_logger(cfg.logger.backend, run.dir, resumed_at=None if run.checkpoint is None else frames,
                         video=cfg.eval.video)

    def constants() -> dict:
        return {"config": OmegaConf.to_container(cfg), "agent": agent_spec(env, actor, parts.qvalue), "normalizer": {},
                "frames": frames}

    critic = FirstCritic(parts.loss, parts.qvalue)  # the trained weights of the first Q network
    best = BestPolicy(run.dir / "best.pt", {"actor": actor, "critic": critic}, constants)
    # each evaluation logs the first Q network's estimate beside the discounted return that followed
    evaluation = Evaluation(parts.eval_env, actor, interval=cfg.eval.interval, max_steps=cfg.eval.max_steps, best=best,
                            stop_at=total_frames, value=critic, gamma=cfg.td3.gamma)
    episodes, rate = EpisodeLog(), FrameRate()
    checkpointer = Checkpointer(run.dir / "checkpoint.pt", cfg.logger.checkpoint_interval, {
        "actor": actor, "critic": critic, "loss": parts.loss, "stepper": stepper, "env": EnvState(env),
        "collector": CollectorState(collector), "evaluation": evaluation, "episodes": episodes, "rng": RNGState(),
    }, constants)
    if run.checkpoint is not None:  # after the collector's first reset: the saved state replaces it
        checkpointer.restore(run.checkpoint)
        stepper.set_learning_rates(actor=cfg.optim.actor_lr or cfg.optim.lr, critic=cfg.optim.lr)  # given now, or the run's
        collector.update_policy_weights_()

    # --------------------------------------------------------------------- training
    updates_per_batch = round(cfg.collector.frames_per_batch * cfg.optim.updates_per_frame)
    loop = TrainingLoop(collector, evaluation=evaluation, checkpointer=checkpointer, logger=logger, frames=frames,
                        total_frames=total_frames, closing=(env, parts.eval_env))
    rate.begin(frames)
    with loop:
        for batch in loop.batches():
            buffer.extend(batch.reshape(-1))  # as it came: truncated at the time limit, terminated at a fall
            frames += batch.numel()
            log_scalars(logger, episodes.log(batch, frames), frames)
            # updates once the buffer holds init_random_frames transitions (a resumed run refills it first)
            if len(buffer) >= cfg.collector.init_random_frames:
                losses = None
                for j in range(updates_per_batch):
                    out = stepper.update(buffer.sample(), parts.loss, buffer)
                    losses = out if losses is None else {key: losses[key] * j / (j + 1) + out[key] / (j + 1)
                                                         for key in out.keys()}
                losses = {k: v.item() for k, v in losses.items()}
                check_finite(losses, frames=frames, parameters={"actor": actor, "loss": parts.loss})  # before any writing
                log_scalars(logger, {"optim_steps": stepper.critic_updates, **losses}, frames)
            if loop.end_of_batch(frames):  # weights, evaluation, checkpoint; a signal stops after this batch
                break
        stopped = loop.stopped_summary(run.dir)  # a signal stopped it: the command that continues it
        if stopped:
            return stopped

        # ---------------------------------------------- final evaluation, summary, figure
        return finish_run(
            run_dir=run.dir, spec=parts.spec, evaluation=evaluation, episodes=episodes, best=best, checkpointer=checkpointer,
            logger=logger, frames=frames, fps=rate.rate(frames), seed=cfg.seed, final_episodes=cfg.eval.final_episodes,
            video=cfg.eval.video, title=f"TD3 {cfg.model} on {parts.robot}", build_env=build_env,
            summary={"eval_episodes_during_training": cfg.env.eval_envs, "updates": stepper.critic_updates,
                     "actor_updates": stepper.actor_updates,
                     # this process's updates (a resumed run's from the resume); the first ones hold the compiles
                     "updates_per_second": stepper.updates / max(stepper.seconds, 1e-9), "updates_this_process": stepper.updates,
                     "update_seconds": stepper.seconds, "first_updates": stepper.first_updates,
                     "first_updates_seconds": stepper.first_updates_seconds, "model": cfg.model, "critic": cfg.critic,
                     "robot": parts.robot, "env": env.env_id, "env_kwargs": parts.spec["env_kwargs"], "seed": cfg.seed,
                     "device": str(run.device),
                     "precision": "bf16" if stepper.autocast_dtype is not None else "fp32"},
        )


if __name__ == "__main__":
    sys.exit(run_command(main))
