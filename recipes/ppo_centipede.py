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
    python recipes/ppo_centipede.py env.legs=[4,6,8]                  # one policy on three sizes at once
    python recipes/ppo_centipede.py policy.distribution=tanh_normal   # every sample inside the bounds
    python recipes/ppo_centipede.py logger.dir=runs/mine logger.backend=tensorboard
    python recipes/ppo_centipede.py resume=runs/mine                  # continue from its checkpoint
    python recipes/ppo_centipede.py collector.workers=2               # 2 collector processes (docs/scaling.md)
    python recipes/ppo_centipede.py device=cpu collector.backend=ray collector.ray_address=auto collector.workers=4
                                            # 4 workers on a Ray cluster's machines (docs/scaling.md; not run here)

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
collector.workers=1 and collector.backend=local; with workers the robots start new episodes,
docs/scaling.md). With a larger
collector.total_frames the learning rate goes on from its value at the checkpoint and decays
linearly to 0 at the new total (it never jumps back up); optim.lr=X sets the rate to go on from.
"""

from __future__ import annotations

from gnnpolicy.process import set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import sys
from dataclasses import dataclass, field
from typing import Any, Optional
from types import SimpleNamespace

import numpy as np
import torch
from omegaconf import OmegaConf
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import StepCounter
from torchrl.objectives.value import GAE

from gnnpolicy.training.collectors import BACKENDS, LAUNCHERS, make_collector
from gnnpolicy.modules import ACTION_DISTRIBUTIONS, MODELS
from gnnpolicy.training import (
    CRITIC_RULES,
    agent_spec,
    build_agent,
    build_env,
    centipede,
    centipede_mix,
    check_resumable,
    load_run,
    transfer_critic,
    transfer_policy,
)
from gnnpolicy.factories.mixed_env import MIXED_NORM_MODES
from gnnpolicy.training.finish import robot_evaluations, train_and_finish
from gnnpolicy.training.hooks import (
    BestPolicy,
    Checkpointer,
    CollectorState,
    EnvState,
    Evaluation,
    RNGState,
    TrainerCounters,
)
from gnnpolicy.training.logger import check_video, make_logger
from gnnpolicy.losses import clip_ppo_loss
from gnnpolicy.training.ppo import LinearDecay, ppo_trainer
from gnnpolicy.transforms import NORM_MODES
from gnnpolicy.training import (
    check_logger,
    GradientStep,
    load_checkpoint,
    new_run_dir,
    parse_overrides,
    resolve_device,
    resumed_run_dir,
)


# ----------------------------------------------------------------------------- config
@dataclass
class EnvConfig:
    legs: Any = 6  # number of legs, any integer >= 4; or a list ([4,6,8]): one GGNN policy on all of them at once
    disabled: Any = False  # CpCentipede: the two back legs' motors removed (with a list of legs: a bool, or one per robot)
    num_envs: int = 32  # robots stepped together; 64 steps each per batch (docs/results.md)
    normalize: str = "element"  # observation normalisation: element | node_type | none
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
    ray_address: Optional[str] = None  # backend=ray: null starts Ray on this machine; auto (or host:port) joins a cluster started with `ray start` (not run here)


@dataclass
class LossConfig:
    gamma: float = 0.99  # discount
    gae_lambda: float = 0.95  # GAE lambda
    clip_epsilon: float = 0.2  # PPO clip range
    critic_coeff: float = 0.5  # weight of the value loss
    entropy_coeff: float = 0.0  # weight of the entropy bonus
    reward_scale: float = 0.1  # rewards times this for the critic and GAE, logged returns unscaled (0.1 vs 1: docs/results.md)


@dataclass
class OptimConfig:
    lr: float = 3e-4  # Adam learning rate (decayed linearly to 0 when anneal_lr)
    anneal_lr: bool = True  # linear decay of the learning rate over collector.total_frames
    max_grad_norm: float = 5.0  # gradient norm clip
    epochs: int = 4  # epochs per iteration (NerveNet: 10; 4 learns as well in less time: docs/results.md)
    minibatch_size: int = 64  # samples per gradient step
    target_kl: float = 0.01  # stop an iteration's epochs when the approx. KL passes it; 0: off
    critic_warmup_frames: int = 0  # frames at the start whose updates train the critic alone (the actor held), whole batches (a multiple of collector.frames_per_batch): fine-tuning a transferred policy with a fresh critic (init=)
    compile: Optional[bool] = None  # torch.compile the loss forward and backward: true | false | null (null: when the actor or critic is a GGNN; docs/results.md)


@dataclass
class EvalConfig:
    interval: int = 100_000  # frames between deterministic evaluations
    max_steps: int = 1000  # steps per evaluation episode
    final_episodes: int = 20  # episodes of the evaluation at the end of the run
    video: bool = False  # an MP4 of one deterministic episode of the final policy (logs/videos; needs the video extra)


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
    init: str = ""  # start from a trained PPO run (folder: its checkpoint.pt; or a file, e.g. best.pt), moved to env's robot: transfer fine-tuning
    init_critic: str = "fresh"  # with init, an MLP critic for another robot: fresh (untrained; fine-tuned better, docs/results.md) | mlpaa (NerveNet's rule)
    env: EnvConfig = field(default_factory=EnvConfig)
    ggnn: GGNNConfig = field(default_factory=GGNNConfig)
    mlp: MLPConfig = field(default_factory=MLPConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)


RESUME_KEYS = ("config", "agent", "actor", "critic", "optimizer", "normalizer", "rng", "env_state", "collector_state",
               "sampler", "trainer", "evaluation", "episodes", "lr_schedule", "frames")


def robot(cfg) -> tuple[str, dict, str]:
    """The env id, its keyword arguments and the robot's name for ``cfg.env`` (of several
    robots: the largest's keyword arguments and all their names)."""
    if not several_robots(cfg):
        return centipede(cfg.env.legs, cfg.env.disabled)
    env_id, bodies, name = centipede_mix(list(cfg.env.legs), cfg.env.disabled)
    return env_id, bodies[-1], name


def several_robots(cfg) -> bool:
    return OmegaConf.is_list(cfg.env.legs) or isinstance(cfg.env.legs, (list, tuple))


MIXED_DEFAULTS = {"critic": "ggnn", "env.normalize": "node_type"}  # what robots of several sizes need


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
    elif cfg.init:
        cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(source_networks(load_checkpoint(cfg.init), argv, cfg.init)))
    if several_robots(cfg):
        given = {arg.split("=")[0] for arg in argv}
        for key, value in MIXED_DEFAULTS.items():  # a resumed or fine-tuned run keeps its own networks
            if key not in given and not cfg.resume and not cfg.init:
                OmegaConf.update(cfg, key, value)
        if (cfg.model, cfg.critic) != ("ggnn", "ggnn") or cfg.env.normalize not in (*MIXED_NORM_MODES, "none"):
            raise ValueError(
                f"env.legs={list(cfg.env.legs)}: robots of several sizes train a GGNN actor and critic "
                f"(model=ggnn critic=ggnn, the defaults then) with env.normalize=node_type or none; got "
                f"model={cfg.model} critic={cfg.critic} env.normalize={cfg.env.normalize}"
                + (f" (those of init={cfg.init})" if cfg.init else "")
            )
        if cfg.eval.video:
            raise ValueError("eval.video=true records one robot; with several (env.legs a list) it is not supported")
        if cfg.collector.backend in ("distributed", "ray") and cfg.env.normalize != "none":
            raise ValueError(f"collector.backend={cfg.collector.backend} with several robots (env.legs={list(cfg.env.legs)}) "
                             "needs env.normalize=none: the learner normalises remote batches with one robot's normaliser")
        robots = len(cfg.env.legs)
        for key, value in (("env.num_envs", cfg.env.num_envs // cfg.collector.workers), ("env.eval_envs", cfg.env.eval_envs),
                           ("eval.final_episodes", cfg.eval.final_episodes)):
            if value < robots:
                per = " per collector worker" if key == "env.num_envs" and cfg.collector.workers > 1 else ""
                raise ValueError(f"{key}={OmegaConf.select(cfg, key)}: env.legs={list(cfg.env.legs)} needs at least one "
                                 f"copy of each of its {robots} robots{per}")
    elif not isinstance(cfg.env.disabled, bool):
        raise ValueError(f"env.disabled={cfg.env.disabled!r}: true or false (a list only with a list of legs)")
    for key in ("model", "critic"):
        if cfg[key] not in MODELS:
            raise ValueError(f"{key}={cfg[key]!r} is not a model; allowed: {', '.join(MODELS)}")
    checks = [
        (cfg.env.normalize in (*NORM_MODES, "none"),
         f"env.normalize={cfg.env.normalize!r}; allowed: {', '.join(NORM_MODES)}, none"),
        (cfg.init_critic in CRITIC_RULES, f"init_critic={cfg.init_critic!r}; allowed: {', '.join(CRITIC_RULES)}"),
        (cfg.policy.distribution in ACTION_DISTRIBUTIONS,
         f"policy.distribution={cfg.policy.distribution!r}; allowed: {', '.join(ACTION_DISTRIBUTIONS)}"),
        (min(cfg.env.num_envs, cfg.env.eval_envs, cfg.eval.final_episodes) >= 1,
         "env.num_envs, env.eval_envs and eval.final_episodes must be at least 1"),
        (cfg.collector.frames_per_batch % cfg.env.num_envs == 0,
         "collector.frames_per_batch must be a multiple of env.num_envs"),
        (cfg.collector.frames_per_batch % cfg.optim.minibatch_size == 0,
         "collector.frames_per_batch must be a multiple of optim.minibatch_size"),
        (cfg.loss.reward_scale > 0, f"loss.reward_scale={cfg.loss.reward_scale}: must be positive"),
        (cfg.optim.critic_warmup_frames >= 0 and cfg.optim.critic_warmup_frames % cfg.collector.frames_per_batch == 0,
         f"optim.critic_warmup_frames={cfg.optim.critic_warmup_frames}: 0 (no warm-up) or a positive multiple of "
         f"collector.frames_per_batch ({cfg.collector.frames_per_batch}): the warm-up is whole batches"),
        (cfg.collector.workers >= 1 and cfg.env.num_envs % cfg.collector.workers == 0,
         f"collector.workers={cfg.collector.workers}: must be at least 1 and divide env.num_envs ({cfg.env.num_envs})"),
        (cfg.collector.backend in BACKENDS,
         f"collector.backend={cfg.collector.backend!r}; allowed: {', '.join(BACKENDS)}"),
        (cfg.collector.launcher in LAUNCHERS,
         f"collector.launcher={cfg.collector.launcher!r}; allowed: {', '.join(LAUNCHERS)}"),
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
        run_dir = new_run_dir(cfg.logger.dir or f"runs/ppo_centipede/{cfg.model}-{cfg.critic}-critic-{robot_name}-s{cfg.seed}")
    return cfg, checkpoint, run_dir, device


def agent(cfg) -> dict:
    """The robot and networks of ``cfg``, as the agent spec that checkpoints keep (gnnpolicy.training)."""
    env_id, env_kwargs, _ = robot(cfg)
    bodies = {"bodies": centipede_mix(list(cfg.env.legs), cfg.env.disabled)[1]} if several_robots(cfg) else {}
    policy = {"distribution": cfg.policy.distribution, "init_log_std": cfg.policy.init_log_std}
    ggnn = {"hidden_size": cfg.ggnn.hidden_size}
    mlp = {"hidden_sizes": list(cfg.mlp.hidden_sizes)}
    return {
        **bodies, "env_id": env_id, "env_kwargs": env_kwargs, "normalize": None if cfg.env.normalize == "none" else cfg.env.normalize,
        "model": cfg.model,
        "actor_kwargs": {**policy, **ggnn, "num_steps": cfg.ggnn.num_steps} if cfg.model == "ggnn" else {**policy, **mlp},
        "critic": cfg.critic,
        "critic_kwargs": {**ggnn, "num_steps": cfg.ggnn.critic_steps} if cfg.critic == "ggnn" else mlp,
    }


def source_networks(source: dict, argv, path: str) -> list[str]:
    """The keys of ``init``'s networks and normalisation (``key=value``): a fine-tuned run keeps
    them; a key given now that differs raises, naming both values."""
    spec = source.get("agent")
    if spec is None or spec.get("algorithm", "ppo") != "ppo":
        raise ValueError(f"init={path} is not a PPO run of this recipe (its checkpoint holds "
                         f"{'no agent' if spec is None else spec.get('algorithm') + ' networks'}); PPO fine-tunes PPO runs")
    actor, critic = spec["actor_kwargs"], spec["critic_kwargs"]
    keys = {"model": spec["model"], "critic": spec["critic"], "env.normalize": spec["normalize"] or "none",
            "policy.distribution": actor["distribution"], "policy.init_log_std": actor["init_log_std"]}
    for kind, kwargs, steps in ((spec["model"], actor, "ggnn.num_steps"), (spec["critic"], critic, "ggnn.critic_steps")):
        if kind == "ggnn":
            keys |= {"ggnn.hidden_size": kwargs["hidden_size"], steps: kwargs["num_steps"]}
        else:
            keys["mlp.hidden_sizes"] = list(kwargs["hidden_sizes"])
    given = OmegaConf.from_dotlist([arg for arg in argv if arg.split("=")[0] in keys])
    for key, value in keys.items():
        now = OmegaConf.select(given, key)
        if now is not None and (list(now) if OmegaConf.is_list(now) else now) != value:
            raise ValueError(f"init={path} was trained with {key}={value}, and its weights need it; "
                             f"{key}={now} was given")
    return [f"{key}={value}" for key, value in keys.items()]


def build(cfg, device: torch.device) -> SimpleNamespace:
    """The run's parts: envs, actor and critic, GAE, the PPO loss, optimiser, gradient step and buffer."""
    spec = agent(cfg)
    env, actor, critic = build_agent(spec, num_envs=cfg.env.num_envs, seed=cfg.seed)
    env.append_transform(StepCounter())  # episode lengths for the logs
    eval_env = build_env(spec, num_envs=cfg.env.eval_envs, seed=cfg.seed + 10_000)
    if eval_env.normalizer is not None:
        eval_env.normalizer.freeze()
    if cfg.init and not cfg.resume:  # transfer fine-tuning: the trained networks, moved to this robot
        source = load_run(cfg.init)
        actor.load_state_dict(transfer_policy(source.actor, env, normalizer=source.normalizer, freeze=False,
                                              mlpaa=True).state_dict())
        critic.load_state_dict(transfer_critic(source.critic, env, mlp=cfg.init_critic).state_dict())
        source.env.close()
    actor, critic = actor.to(device), critic.to(device)
    loss_module = clip_ppo_loss(actor, critic, clip_epsilon=cfg.loss.clip_epsilon, entropy_coeff=cfg.loss.entropy_coeff,
                                critic_coeff=cfg.loss.critic_coeff)
    # fused: one kernel for all parameters instead of a loop over them.
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=cfg.optim.lr, eps=1e-5, fused=True)
    update = GradientStep(loss_module, optimizer, ["loss_objective", "loss_critic"], ["kl_approx", "clip_fraction"],
                          optional_keys=["loss_entropy"], max_grad_norm=cfg.optim.max_grad_norm,
                          compile=compile_update(cfg))
    # the critic's loss alone, for the warm-up; the actor's loss is only reported
    critic_update = GradientStep(loss_module, optimizer, ["loss_critic"], ["loss_objective", "kl_approx", "clip_fraction"],
                                 max_grad_norm=cfg.optim.max_grad_norm, compile=compile_update(cfg),
                                 params=list(critic.parameters()),
                                 ) if cfg.optim.critic_warmup_frames else None
    return SimpleNamespace(
        env=env, eval_env=eval_env, actor=actor, critic=critic, robot=robot(cfg)[2], spec=spec, loss_module=loss_module,
        advantage=GAE(gamma=cfg.loss.gamma, lmbda=cfg.loss.gae_lambda, value_network=critic, average_gae=False),
        optimizer=optimizer, update=update, critic_update=critic_update,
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
    env, actor = run.env, run.actor
    total_frames = cfg.collector.total_frames
    frames = 0 if checkpoint is None else checkpoint["frames"]
    # With one process the run resumes exactly (physics, episodes in progress); with workers the
    # workers' envs start new episodes (seeded anew) and only the statistics, networks and schedules go on.
    exact = cfg.collector.workers == 1 and cfg.collector.backend == "local"
    if checkpoint is not None and not exact and env.normalizer is not None:  # before the workers start
        env.normalizer.load_state_dict(checkpoint["normalizer"])
    collector = make_collector(
        env, actor, frames_per_batch=cfg.collector.frames_per_batch, total_frames=total_frames - frames,
        workers=cfg.collector.workers, seed=cfg.seed + frames, spec=run.spec, append=[StepCounter], device=device,
        backend=cfg.collector.backend, launcher=cfg.collector.launcher, ray_address=cfg.collector.ray_address or None,
        slurm_kwargs={"slurm_partition": cfg.collector.slurm_partition, "timeout_min": cfg.collector.slurm_timeout_min},
    )
    logger = make_logger(cfg.logger.backend, run_dir, resumed_at=None if checkpoint is None else frames,
                         video=cfg.eval.video)
    schedule = lr_schedule(cfg, checkpoint, argv)
    parts = ppo_trainer(
        collector, run.loss_module, run.update, run.advantage, run.buffer, total_frames=total_frames,
        frames_per_batch=cfg.collector.frames_per_batch, minibatch_size=cfg.optim.minibatch_size,
        epochs=cfg.optim.epochs, target_kl=cfg.optim.target_kl, reward_scale=cfg.loss.reward_scale, logger=logger,
        lr_schedule=(lambda trainer: LinearDecay(trainer, run.optimizer, *schedule)) if cfg.optim.anneal_lr else None,
        critic_update=run.critic_update, critic_warmup_frames=cfg.optim.critic_warmup_frames,
    )
    trainer, stepper, episodes, rate = parts.trainer, parts.stepper, parts.episodes, parts.rate

    # ------------------------------------------------------------ the run's hooks
    def constants() -> dict:
        return {"config": OmegaConf.to_container(cfg), "agent": agent_spec(env, actor, run.critic),
                "lr_schedule": list(schedule), "frames": int(trainer.collected_frames),
                **({} if env.normalizer is not None else {"normalizer": {}})}

    best = BestPolicy(run_dir / "best.pt", {"actor": actor, "critic": run.critic}, constants)
    evaluation = Evaluation(run.eval_env, actor, interval=cfg.eval.interval, max_steps=cfg.eval.max_steps,
                            statistics=None if env.normalizer is None else env.normalizer.state_dict, best=best,
                            stop_at=total_frames)
    evaluation.register(trainer)
    components = {
        "actor": actor, "critic": run.critic, "optimizer": run.optimizer,
        **({"normalizer": env.normalizer} if env.normalizer is not None else {}), "sampler": run.buffer.sampler, "trainer": TrainerCounters(trainer), "evaluation": evaluation,
        "episodes": episodes, "rng": RNGState(),
    }
    if exact:
        components |= {"env_state": EnvState(env), "collector_state": CollectorState(collector)}
    checkpointer = Checkpointer(run_dir / "checkpoint.pt", cfg.logger.checkpoint_interval, components,
                                lambda: {**constants(), **({} if exact else {"env_state": None, "collector_state": None})})
    checkpointer.register(trainer)  # after the evaluation: a checkpoint holds the batch's evaluation
    if checkpoint is not None:  # after the collector's first reset: the saved state replaces it
        checkpointer.restore(checkpoint, optional=("env_state", "collector_state"))
        collector.update_policy_weights_()  # workers hold copies of the policy
    run_dir.mkdir(parents=True, exist_ok=True)

    # ------------------------------------------- training, final evaluation, summary
    summary = train_and_finish(
        trainer, run_dir=run_dir, spec=run.spec, evaluation=evaluation, episodes=episodes, best=best,
        checkpointer=checkpointer, logger=logger, rate=rate, seed=cfg.seed, final_episodes=cfg.eval.final_episodes,
        video=cfg.eval.video, title=f"PPO {cfg.model} on {run.robot}", build_env=build_env,
        summary=lambda: {"eval_episodes_during_training": cfg.env.eval_envs, "model": cfg.model, "critic": cfg.critic,
                         "robot": run.robot, "env": env.env_id, "env_kwargs": run.spec["env_kwargs"], "seed": cfg.seed,
                         "device": str(device), "first_losses": stepper.first_losses,
                         **({"eval_by_robot": robot_evaluations(evaluation, run.spec, episodes=cfg.eval.final_episodes,
                                                                seed=cfg.seed + 20_000)} if several_robots(cfg) else {})},
    )
    env.close()
    run.eval_env.close()
    return summary


if __name__ == "__main__":
    main()
