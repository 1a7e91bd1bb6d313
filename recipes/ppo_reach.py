"""PPO on the reaching tasks with camera images: CNN-GN and its baselines (Oliva et al.).

The image encoder trains on its own after each PPO update, on that batch's images, to predict
the target's normalised coordinates (their Algorithm 1); the policy and value networks read its
features without gradient, computed once per frame when the env steps. Its runs make Table I
(docs/results.md, "Table I: reaching with camera images"). Every key of `Config`
below is a `key=value` override; `--help` lists them with their defaults:

    python recipes/ppo_reach.py                                  # CNN-GN, the planar 2-DoF arm, 1M frames
    python recipes/ppo_reach.py env.task=arm model=gn seed=1     # the GN baseline on the 7-DoF arm (6 joints)
    python recipes/ppo_reach.py model=cnn-mlp-img                # images only
    python recipes/ppo_reach.py policy.input_models=false        # the ablation without input models
    python recipes/ppo_reach.py resume=runs/ppo_reach/cnn-gn-planar-s0

Models: cnn-gn | cnn-mlp | cnn-mlp-img (camera images) | gn | mlp (the full numeric state,
target included; their envs render no images). The PPO settings are the paper's: 20 envs x 256
steps = 5120 frames per batch, 4 epochs of 32 minibatches of 160, clip 0.2, value coefficient
0.5, no entropy bonus, Adam 2.5e-4 with lr_t = lr_0 min(1, 5/4 - t/T).

The loop in `main` is the PPO recipe's, with the paper's learning-rate rule and the encoder's
own epochs on the batch's images after the policy's updates.

Writes into the run folder (logger.dir; default runs/ppo_reach/<model>-<task>-s<seed>) what the
Centipede recipe writes; summary.json adds the final policy's success rate and the encoder's
error on held-out images beside that of always predicting the mean target. resume= is exact.
"""

from __future__ import annotations

from gnnpolicy.process import set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import sys
from dataclasses import dataclass, field

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import StepCounter
from torchrl.objectives.value import GAE

from gnnpolicy.losses import clip_ppo_loss
from gnnpolicy.modules import reach_encoder, without_encoder
from gnnpolicy.nn import TargetHead
from gnnpolicy.training import GradientStep, agent_spec, build_agent, build_env
from gnnpolicy.training.collectors import make_collector
from gnnpolicy.training.config import EvalConfig as SharedEvalConfig, LoggerConfig as SharedLoggerConfig, PPOLossConfig, parse_overrides
from gnnpolicy.training.finish import finish_run
from gnnpolicy.training.guard import check_finite
from gnnpolicy.training.hooks import BestPolicy, Checkpointer, CollectorState, EnvState, EpisodeLog, Evaluation, FrameRate, RNGState
from gnnpolicy.training.logger import log_scalars, make_logger
from gnnpolicy.training.precision import autocast_dtype
from gnnpolicy.training.ppo import first_losses, PPOIteration, explained_variance, minibatch_entries
from gnnpolicy.training.reach_config import (REACH_RESUME_KEYS, check_reach_checkpoint, prepare_reach_config,
                                            reach_agent_spec, reach_run_folder_name)
from gnnpolicy.training.reach_encoder import (EncoderStep, EncoderTraining, HeldLinearDecay, ReachParts, reach_evaluation,
                                              target_radius)
from gnnpolicy.training import seeds
from gnnpolicy.training.run import RunStart, TrainingLoop, run_command, start_run
from gnnpolicy.transforms import ImageFeatures


# ----------------------------------------------------------------------------- config
@dataclass
class EnvConfig:
    task: str = "planar"  # planar (2-DoF, 300 steps) | arm (the 7-DoF arm's first 6 joints, 500 steps)
    num_envs: int = 20  # envs stepped together (the paper: 20)
    eval_envs: int = 10  # episodes of each evaluation during training (one deterministic episode per env)
    image_size: int = 100  # camera image side in pixels
    threads: int = 0  # threads stepping and rendering the envs; 0: one per core


@dataclass
class PolicyConfig:
    input_models: bool = True  # the global and joint input models (false: the ablation without them)
    output: str = "pooled"  # graph models' output: pooled (the paper's) | shared | per_node (the ablations)
    hidden: int = 256  # GCN and MLP width
    image_features: int = 128  # the encoder's feature size m
    init_log_std: float = 0.0  # initial log-std, relative to half the action range
    end_effector_edges: bool = True  # graph models: edges from the last joint to every other (the paper's)


@dataclass
class EncoderConfig:
    lr: float = 1e-3  # Adam's rate for the encoder's own training
    epochs: int = 1  # epochs over each batch's images after its PPO update
    minibatch_size: int = 160  # images per encoder step


@dataclass
class CollectorConfig:
    total_frames: int = 1_000_000  # environment frames to train on (the paper: 1M)
    frames_per_batch: int = 5120  # frames per PPO iteration (20 envs x 256 steps)


@dataclass
class LossConfig(PPOLossConfig):  # gamma, gae_lambda, clip_epsilon, critic_coeff, entropy_coeff
    reward_scale: float = 0.01  # rewards times this for the critic and GAE, logged returns unscaled


@dataclass
class OptimConfig:
    lr: float = 2.5e-4  # Adam's initial learning rate
    anneal_lr: bool = True  # lr_t = lr * min(1, 5/4 - t/T) (the paper's); false: constant
    max_grad_norm: float = 0.5  # gradient norm clip (Stable Baselines 3's, which the paper used)
    epochs: int = 4  # epochs per iteration
    minibatch_size: int = 160  # samples per gradient step (32 minibatches per batch)
    target_kl: float = 0.0  # stop an iteration's epochs when the approx. KL passes it; 0: off (the paper's)
    precision: str = "fp32"  # the PPO loss's and the image encoder's forward: fp32 | bf16 (mixed, autocast) | auto (bf16 where the CPU or GPU computes it natively)


@dataclass
class EvalConfig(SharedEvalConfig):
    interval: int = 51_200  # frames between deterministic evaluations (every 10 batches)
    max_steps: int = 500  # steps per evaluation episode (the tasks end at 300 / 500)
    final_episodes: int = 50  # episodes of the evaluation at the end of the run


@dataclass
class LoggerConfig(SharedLoggerConfig):
    checkpoint_interval: int = 51_200  # frames between checkpoints (a kill loses at most this)


@dataclass
class Config:
    model: str = "cnn-gn"  # cnn-gn | cnn-mlp | cnn-mlp-img | gn | mlp
    seed: int = 0  # seeds torch, numpy and the envs
    device: str = "auto"  # where the networks run: auto (cuda when present) | cpu | cuda
    resume: str = ""  # a run folder (or checkpoint file) to continue
    env: EnvConfig = field(default_factory=EnvConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)


def build(cfg, device: torch.device) -> ReachParts:
    """The run's parts: envs, actor and critic (whole, and without the encoder for the loss), the
    encoder's own training step, GAE, the PPO loss, optimiser, gradient step and buffer."""
    spec = reach_agent_spec(cfg)
    env, actor, critic = build_agent(spec, num_envs=cfg.env.num_envs, seed=cfg.seed, num_threads=cfg.env.threads or None)
    encoder = reach_encoder(actor)
    if encoder is not None:
        env.append_transform(ImageFeatures(encoder))  # features once per frame, for the policy, GAE and the loss
    env.append_transform(StepCounter())  # episode lengths for the logs
    # The evaluation envs have no ImageFeatures: the whole actor encodes their images itself.
    eval_env = build_env(spec, num_envs=cfg.env.eval_envs, seed=cfg.seed + seeds.EVAL, num_threads=cfg.env.threads or None)
    actor, critic = actor.to(device), critic.to(device)
    policy, value = without_encoder(actor), without_encoder(critic)
    loss_module = clip_ppo_loss(policy, value, clip_epsilon=cfg.loss.clip_epsilon, entropy_coeff=cfg.loss.entropy_coeff,
                                critic_coeff=cfg.loss.critic_coeff)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=cfg.optim.lr, eps=1e-5)
    precision = autocast_dtype(cfg.optim.precision, device)
    update = GradientStep(loss_module, optimizer, ["loss_objective", "loss_critic"], ["kl_approx", "clip_fraction"],
                          optional_keys=["loss_entropy"], max_grad_norm=cfg.optim.max_grad_norm, autocast_dtype=precision)
    head = TargetHead(cfg.policy.image_features).to(device) if encoder is not None else None
    return ReachParts(
        env, eval_env, actor, critic, loss_module,
        GAE(gamma=cfg.loss.gamma, lmbda=cfg.loss.gae_lambda, value_network=value, average_gae=False), optimizer, update,
        None, ReplayBuffer(storage=LazyTensorStorage(cfg.collector.frames_per_batch, device=device),
                           sampler=SamplerWithoutReplacement(), batch_size=cfg.optim.minibatch_size),
        f"{cfg.env.task} reaching", spec, policy=policy, encoder=encoder, head=head,
        encoder_step=EncoderStep(encoder, head, lr=cfg.encoder.lr, autocast_dtype=precision) if encoder is not None else None)


def config(argv) -> DictConfig:
    """The config with ``argv``'s overrides, checked."""
    return prepare_reach_config(parse_overrides(Config, argv), list(argv))


def start(argv) -> RunStart:
    """The config with ``argv``'s overrides, checked, and the run folder and checkpoint (nothing written yet)."""
    return start_run(Config, argv, algorithm="ppo", resume_keys=REACH_RESUME_KEYS, prepare=prepare_reach_config,
                     agent=reach_agent_spec, run_dir=reach_run_folder_name, check_checkpoint=check_reach_checkpoint)


def main(argv=None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    run = start(argv)
    cfg, frames, total_frames = run.cfg, run.frames, run.cfg.collector.total_frames
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)

    # ------------------------------------------------- envs, networks, loss, collector, buffer
    parts = build(cfg, run.device)
    env, actor, critic, optimizer, buffer = parts.env, parts.actor, parts.critic, parts.optimizer, parts.buffer
    collector = make_collector(env, parts.policy, frames_per_batch=cfg.collector.frames_per_batch,
                               total_frames=max(total_frames - frames, cfg.collector.frames_per_batch),
                               seed=cfg.seed + frames, device=run.device)
    schedule = HeldLinearDecay(cfg.optim.lr, total_frames)  # lr_t = lr_0 min(1, 5/4 - t/T)
    encoder_training = None if parts.encoder is None else EncoderTraining(  # Algorithm 1: the encoder's own epochs
        parts.encoder_step, radius=target_radius(env), epochs=cfg.encoder.epochs, minibatch_size=cfg.encoder.minibatch_size)

    # --------------------------------------- logger, evaluation with best.pt, checkpoints
    logger = make_logger(cfg.logger.backend, run.dir, resumed_at=None if run.checkpoint is None else frames,
                         video=cfg.eval.video)

    # the run's first losses (a resumed run's are its first process's, kept in its checkpoints)
    losses = None if run.checkpoint is None else run.checkpoint.get("first_losses")

    def constants() -> dict:
        return {"config": OmegaConf.to_container(cfg), "agent": agent_spec(env, actor, critic), "first_losses": losses,
                "normalizer": {}, "frames": frames}

    best = BestPolicy(run.dir / "best.pt", {"actor": actor, "critic": critic}, constants)
    evaluation = Evaluation(parts.eval_env, actor, interval=cfg.eval.interval, max_steps=cfg.eval.max_steps, best=best,
                            stop_at=total_frames, terminated_name="success_rate")
    episodes, rate = EpisodeLog(terminated_name="success_rate"), FrameRate()
    components = {"actor": actor, "critic": critic, "optimizer": optimizer, "sampler": buffer.sampler,
                  "evaluation": evaluation, "episodes": episodes, "rng": RNGState(), "env_state": EnvState(env),
                  "collector_state": CollectorState(collector)}
    if encoder_training is not None:  # the encoder's weights are the actor's; its head and optimiser go beside them
        components |= {"encoder_training": encoder_training, "target_head": parts.head}
    checkpointer = Checkpointer(run.dir / "checkpoint.pt", cfg.logger.checkpoint_interval, components, constants)
    if run.checkpoint is not None:  # after the collector's first reset: the saved state replaces it
        checkpointer.restore(run.checkpoint)
        collector.update_policy_weights_()
        if parts.encoder_step is not None:  # an encoder.lr given now wins over the saved optimiser's
            for group in parts.encoder_step.optimizer.param_groups:
                group["lr"] = cfg.encoder.lr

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
            with torch.no_grad():  # GAE once per batch, on rewards scaled for the critic
                batch["next", "reward"] = batch["next", "reward"] * cfg.loss.reward_scale
                parts.advantage(batch)
            # PPO reads the encoded features; the encoder's own training reads the batch's images
            buffer.extend(minibatch_entries(batch, parts.loss_module).exclude("pixels", ("next", "pixels")).reshape(-1))
            log_scalars(logger, episodes.log(batch, frames), frames)
            iteration = PPOIteration(cfg.optim.target_kl)
            for _ in range(cfg.optim.epochs):
                for _ in range(minibatches):
                    iteration.add(parts.update(buffer.sample()))
                if iteration.end_epoch():
                    break
            scalars = iteration.scalars()
            check_finite(scalars, frames=frames)  # before anything of this batch is written
            losses = first_losses(losses, scalars)
            log_scalars(logger, {**scalars, "train/lr": optimizer.param_groups[0]["lr"],
                                 "train/explained_variance": explained_variance(batch), "train/fps": rate.rate(frames),
                                 **({"train/action_scale": batch["scale"].mean().item()} if "scale" in batch.keys() else {})},
                        frames)
            encoder = {} if encoder_training is None else {"train/encoder_loss": encoder_training.train_on(batch)}
            check_finite(encoder, frames=frames, parameters={"actor": actor, "critic": critic})  # the encoder's too
            log_scalars(logger, encoder, frames)
            if loop.end_of_batch(frames):  # weights, evaluation, checkpoint; a signal stops after this batch
                break
        stopped = loop.stopped_summary(run.dir)  # a signal stopped it: the command that continues it
        if stopped:
            return stopped

        # ------------------------- final evaluation, success rate, encoder's held-out error, summary
        def task_summary() -> dict:  # the final policy on fresh episodes: success rate, the encoder's error
            held_out = build_env(parts.spec, num_envs=cfg.eval.final_episodes, seed=cfg.seed + seeds.HELD_OUT)
            try:
                reach = reach_evaluation(held_out, actor, encoder=parts.encoder, head=parts.head,
                                         radius=target_radius(env), max_steps=cfg.eval.max_steps)
            finally:
                held_out.close()
            return {"success_rate": reach["success_rate"], "held_out": reach, "model": cfg.model, "task": cfg.env.task,
                    "env": env.env_id, "seed": cfg.seed, "device": str(run.device),
                    "precision": "bf16" if parts.update.autocast_dtype is not None else "fp32", "first_losses": losses,
                    "eval_episodes_during_training": cfg.env.eval_envs}

        return finish_run(
            run_dir=run.dir, spec=parts.spec, evaluation=evaluation, episodes=episodes, best=best, checkpointer=checkpointer,
            logger=logger, frames=frames, fps=rate.rate(frames), seed=cfg.seed, final_episodes=cfg.eval.final_episodes,
            video=cfg.eval.video, title=f"PPO {cfg.model} on {cfg.env.task} reaching", build_env=build_env,
            summary=task_summary,
        )


if __name__ == "__main__":
    sys.exit(run_command(main))
