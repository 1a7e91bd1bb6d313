"""PPO on the reaching tasks with camera images: CNN-GN and its baselines (Oliva et al.).

The image encoder trains on its own after each PPO update, on that batch's images, to predict
the target's normalised coordinates (their Algorithm 1); the policy and value networks read its
features without gradient, computed once per frame when the env steps. Every key of `Config`
below is a `key=value` override; `--help` lists them with their defaults:

    python recipes/ppo_reach.py                                  # CNN-GN, the planar 2-DoF arm, 1M frames
    python recipes/ppo_reach.py env.task=arm model=gn seed=1     # the GN baseline on the 7-DoF arm (6 joints)
    python recipes/ppo_reach.py model=cnn-mlp-img                # images only
    python recipes/ppo_reach.py policy.input_models=false        # the ablation without input models
    python recipes/ppo_reach.py policy.output=shared             # node-level actions from a shared output layer
    python recipes/ppo_reach.py resume=runs/ppo_reach/cnn-gn-planar-s0

Models: cnn-gn | cnn-mlp | cnn-mlp-img (camera images) | gn | mlp (the full numeric state,
target included; their envs render no images). The PPO settings are the paper's: 20 envs x 256
steps = 5120 frames per batch, 4 epochs of 32 minibatches of 160, clip 0.2, value coefficient
0.5, no entropy bonus, Adam 2.5e-4 with lr_t = lr_0 min(1, 5/4 - t/T).

Writes into the run folder (logger.dir; default runs/ppo_reach/<model>-<task>-s<seed>) what the
Centipede recipe writes: TorchRL logger scalars, checkpoint.pt (every logger.checkpoint_interval
frames), best.pt, reward_curve.png and summary.json, which adds the final policy's success rate
and the encoder's error on held-out images beside that of always predicting the mean target.
A resumed run goes on exactly where its checkpoint was taken.
"""

from __future__ import annotations

from gnnpolicy.process import set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import sys
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import torch
from omegaconf import OmegaConf
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import StepCounter
from torchrl.objectives.value import GAE

from gnnpolicy.training.collectors import make_collector
from gnnpolicy.modules import IMAGE_MODELS, OUTPUT_MODELS, REACH_MODELS, reach_encoder, without_encoder
from gnnpolicy.nn import TargetHead
from gnnpolicy.training.reach_encoder import EncoderStep
from gnnpolicy.training import agent_spec, build_agent, build_env, check_resumable
from gnnpolicy.training.finish import train_and_finish
from gnnpolicy.training.hooks import (
    BestPolicy,
    Checkpointer,
    CollectorState,
    EnvState,
    EpisodeLog,
    Evaluation,
    RNGState,
    TrainerCounters,
)
from gnnpolicy.training.logger import check_video, make_logger
from gnnpolicy.losses import clip_ppo_loss
from gnnpolicy.training.ppo import ppo_trainer
from gnnpolicy.training.reach_encoder import EncoderTraining, HeldLinearDecay, reach_evaluation, target_radius
from gnnpolicy.transforms import ImageFeatures
from gnnpolicy.training import (
    GradientStep,
    check_logger,
    load_checkpoint,
    new_run_dir,
    parse_overrides,
    resolve_device,
    resumed_run_dir,
)

TASKS = {"planar": "gnnpolicy/PlanarReach-v0", "arm": "gnnpolicy/ArmReach-v0"}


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
class LossConfig:
    gamma: float = 0.99  # discount
    gae_lambda: float = 0.95  # GAE lambda
    clip_epsilon: float = 0.2  # PPO clip range
    critic_coeff: float = 0.5  # weight of the value loss
    entropy_coeff: float = 0.0  # weight of the entropy bonus
    reward_scale: float = 0.01  # rewards times this for the critic and GAE, logged returns unscaled (0.01 vs 1: docs/results.md)


@dataclass
class OptimConfig:
    lr: float = 2.5e-4  # Adam's initial learning rate
    anneal_lr: bool = True  # lr_t = lr * min(1, 5/4 - t/T) (the paper's); false: constant
    max_grad_norm: float = 0.5  # gradient norm clip (Stable Baselines 3's, which the paper used)
    epochs: int = 4  # epochs per iteration
    minibatch_size: int = 160  # samples per gradient step (32 minibatches per batch)
    target_kl: float = 0.0  # stop an iteration's epochs when the approx. KL passes it; 0: off (the paper's)


@dataclass
class EvalConfig:
    interval: int = 51_200  # frames between deterministic evaluations (every 10 batches)
    max_steps: int = 500  # steps per evaluation episode (the tasks end at 300 / 500)
    final_episodes: int = 50  # episodes of the evaluation at the end of the run
    video: bool = False  # an MP4 of one deterministic episode of the final policy (needs the video extra)


@dataclass
class LoggerConfig:
    backend: str = "csv"  # csv | tensorboard | wandb
    dir: str = ""  # the run folder; default: runs/ppo_reach/<model>-<task>-s<seed>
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


RESUME_KEYS = ("config", "agent", "actor", "critic", "optimizer", "rng", "env_state", "collector_state", "sampler",
               "trainer", "evaluation", "episodes", "frames")


def load_config(argv):
    """The config, the checkpoint to resume (or None), the run folder and the device; every check
    runs here, before anything is written."""
    cfg = parse_overrides(Config, argv)
    checkpoint = None
    if cfg.resume:
        checkpoint = load_checkpoint(cfg.resume)
        missing = [key for key in RESUME_KEYS if key not in checkpoint]
        if missing:
            raise ValueError(f"{cfg.resume} is not a training checkpoint of this recipe (it has no {missing}); "
                             "resume a run folder of recipes/ppo_reach.py")
        cfg = OmegaConf.merge(parse_overrides(Config, []), checkpoint["config"], OmegaConf.from_dotlist(list(argv)))
        if cfg.model in IMAGE_MODELS and not {"encoder_training", "target_head"} <= set(checkpoint):
            raise ValueError(f"{cfg.resume} has no image encoder's training state (encoder_training, target_head): "
                             "it is not a checkpoint of this recipe's image models")
    checks = [
        (cfg.model in REACH_MODELS, f"model={cfg.model!r}; allowed: {', '.join(REACH_MODELS)}"),
        (cfg.env.task in TASKS, f"env.task={cfg.env.task!r}; allowed: {', '.join(TASKS)}"),
        (cfg.policy.output in OUTPUT_MODELS, f"policy.output={cfg.policy.output!r}; allowed: {', '.join(OUTPUT_MODELS)}"),
        (cfg.policy.output == "pooled" or cfg.model in ("cnn-gn", "gn"),
         f"policy.output={cfg.policy.output!r} is an ablation of the graph models (cnn-gn, gn), not of {cfg.model}"),
        (min(cfg.env.num_envs, cfg.env.eval_envs, cfg.eval.final_episodes) >= 1,
         "env.num_envs, env.eval_envs and eval.final_episodes must be at least 1"),
        (cfg.collector.frames_per_batch % cfg.env.num_envs == 0,
         "collector.frames_per_batch must be a multiple of env.num_envs"),
        (cfg.collector.frames_per_batch % cfg.optim.minibatch_size == 0,
         "collector.frames_per_batch must be a multiple of optim.minibatch_size"),
        (cfg.loss.reward_scale > 0, f"loss.reward_scale={cfg.loss.reward_scale}: must be positive"),
        (cfg.encoder.epochs >= 0 and cfg.encoder.minibatch_size >= 1,
         "encoder.epochs must be at least 0 and encoder.minibatch_size at least 1"),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(message)
    check_logger(cfg.logger.backend)
    if cfg.eval.video:
        check_video(cfg.logger.backend)
    device = resolve_device(cfg.device)
    if cfg.resume:
        run_dir = resumed_run_dir(cfg.resume)
        check_resumable(checkpoint, agent(cfg), cfg.collector.total_frames,
                        finished=(run_dir / "summary.json").exists())
    else:
        run_dir = new_run_dir(cfg.logger.dir or f"runs/ppo_reach/{cfg.model}-{cfg.env.task}-s{cfg.seed}")
    return cfg, checkpoint, run_dir, device


def agent(cfg) -> dict:
    """The task and networks of ``cfg``, as the agent spec that checkpoints keep (gnnpolicy.training)."""
    kwargs = {"input_models": cfg.policy.input_models, "output": cfg.policy.output, "hidden": cfg.policy.hidden,
              "image_size": None, "image_features": cfg.policy.image_features, "init_log_std": cfg.policy.init_log_std,
              "end_effector_edges": cfg.policy.end_effector_edges}
    return {"env_id": TASKS[cfg.env.task], "normalize": None,
            "env_kwargs": {"image_size": cfg.env.image_size, "pixels": cfg.model in IMAGE_MODELS},
            "model": cfg.model, "actor_kwargs": kwargs, "critic": cfg.model, "critic_kwargs": kwargs}


def build(cfg, device: torch.device) -> SimpleNamespace:
    """The run's parts: envs, actor and critic (whole, and without the encoder for the loss), the
    encoder's own training step, GAE, the PPO loss, optimiser, gradient step and buffer."""
    spec = agent(cfg)
    env, actor, critic = build_agent(spec, num_envs=cfg.env.num_envs, seed=cfg.seed, num_threads=cfg.env.threads or None)
    encoder = reach_encoder(actor)
    if encoder is not None:
        env.append_transform(ImageFeatures(encoder))  # features once per frame, for the policy, GAE and the loss
    env.append_transform(StepCounter())  # episode lengths for the logs
    # The evaluation envs have no ImageFeatures: the whole actor encodes their images itself.
    eval_env = build_env(spec, num_envs=cfg.env.eval_envs, seed=cfg.seed + 10_000, num_threads=cfg.env.threads or None)
    actor, critic = actor.to(device), critic.to(device)
    policy, value = without_encoder(actor), without_encoder(critic)
    loss_module = clip_ppo_loss(policy, value, clip_epsilon=cfg.loss.clip_epsilon, entropy_coeff=cfg.loss.entropy_coeff,
                                critic_coeff=cfg.loss.critic_coeff)
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=cfg.optim.lr, eps=1e-5)
    update = GradientStep(loss_module, optimizer, ["loss_objective", "loss_critic"], ["kl_approx", "clip_fraction"],
                          optional_keys=["loss_entropy"], max_grad_norm=cfg.optim.max_grad_norm)
    head = TargetHead(cfg.policy.image_features).to(device) if encoder is not None else None
    return SimpleNamespace(
        env=env, eval_env=eval_env, actor=actor, critic=critic, policy=policy, spec=spec, loss_module=loss_module,
        encoder=encoder, head=head,
        encoder_step=EncoderStep(encoder, head, lr=cfg.encoder.lr) if encoder is not None else None,
        advantage=GAE(gamma=cfg.loss.gamma, lmbda=cfg.loss.gae_lambda, value_network=value, average_gae=False),
        optimizer=optimizer, update=update,
        buffer=ReplayBuffer(storage=LazyTensorStorage(cfg.collector.frames_per_batch, device=device),
                            sampler=SamplerWithoutReplacement(), batch_size=cfg.optim.minibatch_size),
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
    collector = make_collector(env, run.policy, frames_per_batch=cfg.collector.frames_per_batch,
                               total_frames=total_frames - frames, seed=cfg.seed + frames, device=device)
    logger = make_logger(cfg.logger.backend, run_dir, resumed_at=None if checkpoint is None else frames,
                         video=cfg.eval.video)
    parts = ppo_trainer(
        collector, run.loss_module, run.update, run.advantage, run.buffer, total_frames=total_frames,
        frames_per_batch=cfg.collector.frames_per_batch, minibatch_size=cfg.optim.minibatch_size,
        epochs=cfg.optim.epochs, target_kl=cfg.optim.target_kl, reward_scale=cfg.loss.reward_scale, logger=logger,
        lr_schedule=(lambda trainer: HeldLinearDecay(trainer, run.optimizer, cfg.optim.lr, total_frames))
        if cfg.optim.anneal_lr else None,
        episodes=EpisodeLog(terminated_name="success_rate"),
        buffer_exclude=("pixels", ("next", "pixels")),  # PPO reads the features; the encoder's step keeps the batch
    )
    trainer, stepper, episodes, rate = parts.trainer, parts.stepper, parts.episodes, parts.rate

    # ------------------------------------------------------------ the run's hooks
    encoder_training = None
    if run.encoder is not None:  # Algorithm 1: the encoder's own epochs after the policy's
        encoder_training = EncoderTraining(run.encoder_step, radius=target_radius(env), epochs=cfg.encoder.epochs,
                                           minibatch_size=cfg.encoder.minibatch_size)
        encoder_training.register(trainer)

    def constants() -> dict:
        return {"config": OmegaConf.to_container(cfg), "agent": agent_spec(env, actor, run.critic), "normalizer": {},
                "frames": int(trainer.collected_frames)}

    best = BestPolicy(run_dir / "best.pt", {"actor": actor, "critic": run.critic}, constants)
    evaluation = Evaluation(run.eval_env, actor, interval=cfg.eval.interval, max_steps=cfg.eval.max_steps, best=best,
                            stop_at=total_frames)
    evaluation.register(trainer)
    components = {
        "actor": actor, "critic": run.critic, "optimizer": run.optimizer, "sampler": run.buffer.sampler,
        "trainer": TrainerCounters(trainer), "evaluation": evaluation, "episodes": episodes, "rng": RNGState(),
        "env_state": EnvState(env), "collector_state": CollectorState(collector),
    }
    if encoder_training is not None:  # the encoder's weights are the actor's; its head and optimiser go beside them
        components |= {"encoder_training": encoder_training, "target_head": run.head}
    checkpointer = Checkpointer(run_dir / "checkpoint.pt", cfg.logger.checkpoint_interval, components, constants)
    checkpointer.register(trainer)  # after the evaluation: a checkpoint holds the batch's evaluation
    if checkpoint is not None:  # after the collector's first reset: the saved state replaces it
        checkpointer.restore(checkpoint)
        collector.update_policy_weights_()
        if run.encoder_step is not None:  # an encoder.lr given now wins over the saved optimiser's
            for group in run.encoder_step.optimizer.param_groups:
                group["lr"] = cfg.encoder.lr
    run_dir.mkdir(parents=True, exist_ok=True)

    # ------------------------------------------- training, final evaluation, summary
    def task_summary() -> dict:
        """The final policy on fresh episodes: success rate, and the encoder's held-out error."""
        held_out = build_env(run.spec, num_envs=cfg.eval.final_episodes, seed=cfg.seed + 40_000)
        try:
            reach = reach_evaluation(held_out, actor, encoder=run.encoder, head=run.head, radius=target_radius(env),
                                     max_steps=cfg.eval.max_steps)
        finally:
            held_out.close()
        return {"success_rate": reach["success_rate"], "held_out": reach, "model": cfg.model, "task": cfg.env.task,
                "env": env.env_id, "seed": cfg.seed, "device": str(device), "first_losses": stepper.first_losses,
                "eval_episodes_during_training": cfg.env.eval_envs}

    summary = train_and_finish(
        trainer, run_dir=run_dir, spec=run.spec, evaluation=evaluation, episodes=episodes, best=best,
        checkpointer=checkpointer, logger=logger, rate=rate, seed=cfg.seed, final_episodes=cfg.eval.final_episodes,
        video=cfg.eval.video, title=f"PPO {cfg.model} on {cfg.env.task} reaching", build_env=build_env,
        summary=task_summary,
    )
    env.close()
    run.eval_env.close()
    return summary


if __name__ == "__main__":
    main()
