"""TD3 with a gated graph network (GGNN) or MLP actor and twin Q networks on NerveNet's Centipede-N.

Rusinov's experiment 4 ("Generalization performance of GNNs for Reinforcement Learning in
Robotics"): the first off-policy training of a recurrent GNN policy, after three changes: the
time limit is a truncation (targets bootstrap through it; TorchRL's TD3Loss stops only at
`terminated`), Adam at 3e-4, and an output stage of tanh times the motor bounds (`td3.output_stage`;
`td3.activation=relu` broke training in the report). Every key of `Config` below is a
`key=value` override; `--help` lists them with their defaults:

    python recipes/td3_centipede.py                                      # GGNN, Centipede-6, 200k frames
    python recipes/td3_centipede.py model=mlp seed=1
    python recipes/td3_centipede.py optim.updates_per_frame=0.25         # 1 update per 4 frames
    python recipes/td3_centipede.py td3.output_stage=linear td3.activation=relu   # the ablations
    python recipes/td3_centipede.py resume=runs/td3_centipede/ggnn-Centipede-6-s0

The loop is TorchRL's `Trainer` (`torchrl.trainers`): `Collector` with random actions for the
first `collector.init_random_frames` frames, `ReplayBufferTrainer` on a `TensorDictReplayBuffer`
(`LazyTensorStorage`, optionally prioritised), `TD3Loss` with target-policy smoothing (noise in
units of the motors' half range, as Fujimoto's code; gnnpolicy's `FirstCriticTD3Loss`, whose
actor loss runs only the first Q network), gnnpolicy's `TD3Stepper` (delayed actor and
`SoftUpdate` target steps, each loss's forward and backward compiled for the GGNN), `AdditiveGaussianModule` exploration, and gnnpolicy's run hooks
(`gnnpolicy.training`: episode logs, evaluation and `best.pt`, checkpoints). Observations are not
normalised (as in Fujimoto's and the report's TD3 code): a running normaliser would change the
meaning of the observations already in the replay buffer.

Writes into the run folder (logger.dir; default runs/td3_centipede/<model>-<robot>-s<seed>):
TorchRL logger scalars, checkpoint.pt (atomic, every logger.checkpoint_interval frames), best.pt,
reward_curve.png and summary.json, as the PPO recipe. Resuming (resume=RUN) restores the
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
from types import SimpleNamespace
from typing import Optional

import numpy as np
import torch
from omegaconf import OmegaConf
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer, TensorDictReplayBuffer
from torchrl.envs import StepCounter
from torchrl.objectives import SoftUpdate
from torchrl.trainers import ReplayBufferTrainer, Trainer, UpdateWeights

from gnnpolicy.training.collectors import make_collector
from gnnpolicy.modules import MODELS
from gnnpolicy.modules.deterministic import OUTPUT_STAGES, make_td3_actor_critic, td3_exploration, td3_noise
from gnnpolicy.nn.ggnn import ACTIVATIONS
from gnnpolicy.losses.td3_loss import FirstCriticTD3Loss
from gnnpolicy.training import agent_spec, build_env, centipede, check_resumable
from gnnpolicy.training.finish import train_and_finish
from gnnpolicy.training.hooks import (
    BestPolicy,
    Checkpointer,
    CollectorState,
    EnvState,
    EpisodeLog,
    Evaluation,
    FirstCritic,
    FrameRate,
    ReplayFill,
    ReplayWarmup,
    RNGState,
    TrainerCounters,
)
from gnnpolicy.training.logger import check_video, make_logger
from gnnpolicy.training.td3 import TD3Stepper
from gnnpolicy.training import (
    check_logger,
    load_checkpoint,
    new_run_dir,
    parse_overrides,
    resolve_device,
    resumed_run_dir,
)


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
    critic_steps: int = 2  # the Q networks' propagation steps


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
    updates_per_frame: float = 1.0  # updates per collected frame (Fujimoto: 1)
    compile: Optional[bool] = None  # torch.compile each loss's forward and backward: true | false | null (null: for the GGNN; docs/results.md)


@dataclass
class EvalConfig:
    interval: int = 10_000  # frames between deterministic evaluations
    max_steps: int = 1000  # steps per evaluation episode
    final_episodes: int = 20  # episodes of the evaluation at the end of the run
    video: bool = False  # an MP4 of one deterministic episode of the final policy (logs/videos; needs the video extra)


@dataclass
class LoggerConfig:
    backend: str = "csv"  # csv | tensorboard | wandb
    dir: str = ""  # the run folder; default: runs/td3_centipede/<model>-<robot>-s<seed>
    checkpoint_interval: int = 10_000  # frames between checkpoints (a kill loses at most this)


@dataclass
class Config:
    model: str = "ggnn"  # the actor and Q networks: ggnn | mlp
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


def robot(cfg) -> tuple[str, dict, str]:
    """The env id, its keyword arguments and the robot's name for ``cfg.env``."""
    return centipede(cfg.env.legs, cfg.env.disabled)


def load_config(argv):
    """The config, the checkpoint to resume (or None), the run folder and the device; every check
    runs here, before anything is written."""
    cfg = parse_overrides(Config, argv)
    checkpoint = None
    if cfg.resume:
        checkpoint = load_checkpoint(cfg.resume)
        if checkpoint.get("agent", {}).get("algorithm") != "td3" or "trainer" not in checkpoint:
            raise ValueError(f"{cfg.resume} is not a training checkpoint of this recipe (a PPO run, or a best.pt "
                             "policy file, cannot be resumed here)")
        # The run goes on with its own config; overrides given now (e.g. more frames) win.
        cfg = OmegaConf.merge(parse_overrides(Config, []), checkpoint["config"], OmegaConf.from_dotlist(list(argv)))
    checks = [
        (cfg.model in MODELS, f"model={cfg.model!r}; allowed: {', '.join(MODELS)}"),
        (cfg.td3.output_stage in OUTPUT_STAGES, f"td3.output_stage={cfg.td3.output_stage!r}; allowed: {', '.join(OUTPUT_STAGES)}"),
        (cfg.td3.activation in ACTIVATIONS, f"td3.activation={cfg.td3.activation!r}; allowed: {', '.join(ACTIVATIONS)}"),
        (min(cfg.env.num_envs, cfg.env.eval_envs, cfg.eval.final_episodes) >= 1,
         "env.num_envs, env.eval_envs and eval.final_episodes must be at least 1"),
        (cfg.collector.frames_per_batch % cfg.env.num_envs == 0,
         f"collector.frames_per_batch ({cfg.collector.frames_per_batch}) must be a multiple of env.num_envs ({cfg.env.num_envs})"),
        (round(cfg.collector.frames_per_batch * cfg.optim.updates_per_frame) >= 1,
         f"optim.updates_per_frame={cfg.optim.updates_per_frame} gives no update per batch of "
         f"{cfg.collector.frames_per_batch} frames; it must be at least 1 / collector.frames_per_batch"),
        (cfg.buffer.batch_size >= 1 and cfg.buffer.size >= cfg.buffer.batch_size,
         f"buffer.size ({cfg.buffer.size}) must be at least buffer.batch_size ({cfg.buffer.batch_size}) >= 1"),
        (min(cfg.buffer.size, cfg.collector.total_frames) >= cfg.collector.init_random_frames,
         f"the replay buffer (buffer.size={cfg.buffer.size}, at most collector.total_frames) must hold "
         f"collector.init_random_frames ({cfg.collector.init_random_frames}): the updates wait until it holds that many"),
        (cfg.collector.init_random_frames >= cfg.buffer.batch_size,
         f"collector.init_random_frames ({cfg.collector.init_random_frames}) must be at least buffer.batch_size "
         f"({cfg.buffer.batch_size}): the first update samples that many transitions"),
        (cfg.td3.policy_delay >= 1, f"td3.policy_delay={cfg.td3.policy_delay}: must be at least 1"),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(message)
    check_logger(cfg.logger.backend)
    if cfg.eval.video:
        check_video(cfg.logger.backend)
    device = resolve_device(cfg.device)
    _, _, robot_name = robot(cfg)
    if cfg.resume:
        run_dir = resumed_run_dir(cfg.resume)
        check_resumable(checkpoint, agent(cfg), cfg.collector.total_frames,
                        finished=(run_dir / "summary.json").exists())
    else:
        run_dir = new_run_dir(cfg.logger.dir or f"runs/td3_centipede/{cfg.model}-{robot_name}-s{cfg.seed}")
    return cfg, checkpoint, run_dir, device


def agent(cfg) -> dict:
    """The robot and networks of ``cfg``, as the agent spec that checkpoints keep (gnnpolicy.training)."""
    env_id, env_kwargs, _ = robot(cfg)
    stages = {"output_stage": cfg.td3.output_stage, "activation": cfg.td3.activation}
    if cfg.model == "ggnn":
        sizes = {"hidden_size": cfg.ggnn.hidden_size, "num_steps": cfg.ggnn.num_steps, "critic_steps": cfg.ggnn.critic_steps}
    else:
        sizes = {"hidden_sizes": list(cfg.mlp.hidden_sizes)}
    return {"env_id": env_id, "env_kwargs": env_kwargs, "normalize": None, "algorithm": "td3", "model": cfg.model,
            "actor_kwargs": {**sizes, **stages}}


def build(cfg, device: torch.device) -> SimpleNamespace:
    """The run's parts: envs, actor, Q networks, exploration policy, loss, stepper, replay buffer."""
    spec = agent(cfg)
    env = build_env(spec, num_envs=cfg.env.num_envs, seed=cfg.seed)
    env.append_transform(StepCounter())  # episode lengths for the logs
    eval_env = build_env(spec, num_envs=cfg.env.eval_envs, seed=cfg.seed + 10_000)
    actor, qvalue = make_td3_actor_critic(cfg.model, env, **spec["actor_kwargs"])
    actor, qvalue = actor.to(device), qvalue.to(device)
    action_spec = env.action_spec_unbatched.to(device)
    loss = FirstCriticTD3Loss(actor, qvalue, action_spec=action_spec, num_qvalue_nets=2, loss_function="l2",
                   **td3_noise(action_spec, cfg.td3.policy_noise, cfg.td3.noise_clip))
    loss.make_value_estimator(gamma=cfg.td3.gamma)
    target_updater = SoftUpdate(loss, tau=cfg.td3.tau)
    stepper = TD3Stepper(
        torch.optim.Adam(loss.actor_network_params.values(True, True), lr=cfg.optim.lr, fused=True),
        torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=cfg.optim.lr, fused=True),
        target_updater, policy_update_delay=cfg.td3.policy_delay,
        compile=cfg.optim.compile if cfg.optim.compile is not None else cfg.model == "ggnn",
    )
    storage = LazyTensorStorage(min(cfg.buffer.size, cfg.collector.total_frames), device=device)
    if cfg.buffer.prioritized:
        buffer = TensorDictPrioritizedReplayBuffer(alpha=0.6, beta=0.4, storage=storage, batch_size=cfg.buffer.batch_size)
    else:
        buffer = TensorDictReplayBuffer(storage=storage, batch_size=cfg.buffer.batch_size)
    return SimpleNamespace(
        env=env, eval_env=eval_env, actor=actor, qvalue=qvalue, robot=robot(cfg)[2], spec=spec, loss=loss,
        exploration=td3_exploration(actor, action_spec, cfg.td3.exploration_noise).to(device), stepper=stepper,
        target_updater=target_updater, buffer=buffer,
    )


def main(argv=None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    cfg, checkpoint, run_dir, device = load_config(argv)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)

    # ----------------------------------------------------------- envs, models, loss
    run = build(cfg, device)
    env, actor = run.env, run.actor
    total_frames = cfg.collector.total_frames
    frames = 0 if checkpoint is None else checkpoint["frames"]
    collector = make_collector(
        env, run.exploration, frames_per_batch=cfg.collector.frames_per_batch, total_frames=total_frames - frames,
        seed=cfg.seed + frames, device=device,
        # A run resumed inside its random phase finishes it; after it, the restored policy refills the buffer.
        init_random_frames=max(0, cfg.collector.init_random_frames - frames),
    )
    logger = make_logger(cfg.logger.backend, run_dir, resumed_at=None if checkpoint is None else frames,
                         video=cfg.eval.video)
    trainer = Trainer(
        collector=collector, total_frames=total_frames, frame_skip=1, loss_module=run.loss,
        optim_steps_per_batch=round(cfg.collector.frames_per_batch * cfg.optim.updates_per_frame),
        optimization_stepper=run.stepper, replay_buffer=run.buffer, logger=logger, log_interval=0,
    )

    # ------------------------------------------------------------ the run's hooks
    ReplayWarmup(run.buffer, cfg.collector.init_random_frames).register(trainer)  # before the sampler
    ReplayFill(run.buffer).register(trainer)  # not ReplayBufferTrainer.extend: it marks every step truncated
    trainer.register_op("process_optim_batch", ReplayBufferTrainer(run.buffer).sample)  # TD3Stepper updates priorities
    UpdateWeights(collector, update_weights_interval=1).register(trainer)
    episodes = EpisodeLog()
    episodes.register(trainer)

    def constants() -> dict:
        return {"config": OmegaConf.to_container(cfg), "agent": agent_spec(env, actor, run.qvalue), "normalizer": {},
                "frames": int(trainer.collected_frames)}

    critic = FirstCritic(run.loss, run.qvalue)  # the trained weights of the first Q network
    best = BestPolicy(run_dir / "best.pt", {"actor": actor, "critic": critic}, constants)
    evaluation = Evaluation(run.eval_env, actor, interval=cfg.eval.interval, max_steps=cfg.eval.max_steps, best=best,
                            stop_at=total_frames)
    evaluation.register(trainer)
    checkpointer = Checkpointer(run_dir / "checkpoint.pt", cfg.logger.checkpoint_interval, {
        "actor": actor, "critic": critic, "loss": run.loss, "stepper": run.stepper, "trainer": TrainerCounters(trainer),
        "env": EnvState(env), "collector": CollectorState(collector), "evaluation": evaluation, "episodes": episodes,
        "rng": RNGState(),
    }, constants)
    checkpointer.register(trainer)
    rate = FrameRate()
    rate.register(trainer)
    if checkpoint is not None:
        checkpointer.restore(checkpoint)
        collector.update_policy_weights_()

    # ------------------------------------------- training, final evaluation, summary
    stepper = run.stepper
    summary = train_and_finish(
        trainer, run_dir=run_dir, spec=run.spec, evaluation=evaluation, episodes=episodes, best=best,
        checkpointer=checkpointer, logger=logger, rate=rate, seed=cfg.seed, final_episodes=cfg.eval.final_episodes,
        video=cfg.eval.video, title=f"TD3 {cfg.model} on {run.robot}", build_env=build_env,
        summary=lambda: {"eval_episodes_during_training": cfg.env.eval_envs, "updates": stepper.critic_updates,
                         "actor_updates": stepper.actor_updates,
                         # this process's updates (a resumed run's from the resume); the first ones hold the compiles
                         "updates_per_second": stepper.updates / max(stepper.seconds, 1e-9),
                         "updates_this_process": stepper.updates, "update_seconds": stepper.seconds,
                         "first_updates": stepper.first_updates, "first_updates_seconds": stepper.first_updates_seconds,
                         "model": cfg.model, "robot": run.robot, "env": env.env_id, "env_kwargs": run.spec["env_kwargs"],
                         "seed": cfg.seed, "device": str(device)},
    )
    env.close()
    run.eval_env.close()
    return summary


if __name__ == "__main__":
    main()
