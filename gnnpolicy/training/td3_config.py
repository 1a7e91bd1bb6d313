"""The checks and the derived values of the TD3 Centipede recipe's config
(``recipes/td3_centipede.py``), written once: the robot, the agent spec a checkpoint keeps, and
what a training checkpoint holds."""

from __future__ import annotations

from omegaconf import DictConfig

from gnnpolicy.modules.actor_critic import MODELS
from gnnpolicy.modules.deterministic import OUTPUT_STAGES
from gnnpolicy.nn.ggnn import ACTIVATIONS
from gnnpolicy.training.agent import centipede
from gnnpolicy.training.config import check_all, check_counts
from gnnpolicy.training.precision import PRECISIONS

__all__ = ["TD3_RESUME_KEYS", "td3_robot", "td3_agent_spec", "prepare_td3_config", "td3_run_folder_name", "check_td3_checkpoint"]

#: What a TD3 training checkpoint holds for an exact resume (the replay buffer is refilled instead).
TD3_RESUME_KEYS = ("config", "agent", "actor", "critic", "loss", "stepper", "env", "collector", "evaluation",
                   "episodes", "rng", "frames")


def td3_robot(cfg: DictConfig) -> tuple[str, dict, str]:
    """The env id, its keyword arguments and the robot's name for ``cfg.env``."""
    return centipede(cfg.env.legs, cfg.env.disabled)


def td3_run_folder_name(cfg: DictConfig) -> str:
    """A new run's default folder: ``runs/td3_centipede/<model>[-mlp-critic]-<robot>-s<seed>``."""
    critic = "-mlp-critic" if cfg.model == "ggnn" and cfg.critic == "mlp" else ""
    return f"runs/td3_centipede/{cfg.model}{critic}-{td3_robot(cfg)[2]}-s{cfg.seed}"


def td3_agent_spec(cfg: DictConfig) -> dict:
    """The robot and networks of ``cfg``, as the agent spec that checkpoints keep."""
    env_id, env_kwargs, _ = td3_robot(cfg)
    stages = {"output_stage": cfg.td3.output_stage, "activation": cfg.td3.activation}
    if cfg.td3.critic_layer_norm:  # recorded only when on, so that earlier runs' specs stay as they were
        stages["critic_layer_norm"] = True
    if cfg.model == "ggnn":
        sizes = {"hidden_size": cfg.ggnn.hidden_size, "num_steps": cfg.ggnn.num_steps, "critic_steps": cfg.ggnn.critic_steps}
        if cfg.critic == "mlp":
            sizes |= {"critic": "mlp", "hidden_sizes": list(cfg.mlp.hidden_sizes)}
    else:
        sizes = {"hidden_sizes": list(cfg.mlp.hidden_sizes)}
    return {"env_id": env_id, "env_kwargs": env_kwargs, "normalize": None, "algorithm": "td3", "model": cfg.model,
            "actor_kwargs": {**sizes, **stages}}


def prepare_td3_config(cfg: DictConfig, argv: list[str]) -> DictConfig:
    """Every check of the TD3 Centipede recipe's config, before anything is written; ``critic``
    left ``null`` becomes the model's kind."""
    if cfg.critic is None:
        cfg.critic = cfg.model
    check_counts(cfg, ("env.num_envs", "env.eval_envs", "eval.final_episodes", "eval.max_steps", "collector.frames_per_batch",
                       "buffer.batch_size", "eval.interval", "logger.checkpoint_interval", "td3.policy_delay"))
    check_all([
        (cfg.model in MODELS, f"model={cfg.model!r}; allowed: {', '.join(MODELS)}"),
        (cfg.critic in MODELS, f"critic={cfg.critic!r}; allowed: ggnn, mlp, null (as model)"),
        (cfg.model == "ggnn" or cfg.critic == "mlp",
         f"critic={cfg.critic!r} with model={cfg.model!r}: an MLP actor trains beside MLP Q networks (critic=mlp or null)"),
        (isinstance(cfg.env.legs, int) and cfg.env.legs >= 4, f"env.legs={cfg.env.legs!r}: a Centipede has 4 legs or more"),
        (0 < cfg.td3.tau <= 1, f"td3.tau={cfg.td3.tau}: the soft target update rate is in (0, 1]"),
        (0 < cfg.td3.gamma <= 1, f"td3.gamma={cfg.td3.gamma}: the discount is in (0, 1]"),
        (cfg.td3.policy_noise >= 0 and cfg.td3.noise_clip >= 0 and cfg.td3.exploration_noise >= 0,
         f"td3.policy_noise, td3.noise_clip and td3.exploration_noise must be at least 0 (got {cfg.td3.policy_noise}, "
         f"{cfg.td3.noise_clip}, {cfg.td3.exploration_noise})"),
        (cfg.optim.lr > 0, f"optim.lr={cfg.optim.lr}: must be positive"),
        (cfg.optim.updates_per_frame > 0, f"optim.updates_per_frame={cfg.optim.updates_per_frame}: must be positive"),
        (cfg.optim.actor_lr is None or cfg.optim.actor_lr > 0, f"optim.actor_lr={cfg.optim.actor_lr}: must be positive (or null: optim.lr)"),
        (not cfg.td3.critic_layer_norm or cfg.critic == "mlp",
         f"td3.critic_layer_norm=true applies to MLP Q networks; critic={cfg.critic!r}: pass critic=mlp"),
        (cfg.td3.output_stage in OUTPUT_STAGES, f"td3.output_stage={cfg.td3.output_stage!r}; allowed: {', '.join(OUTPUT_STAGES)}"),
        (cfg.td3.activation in ACTIVATIONS, f"td3.activation={cfg.td3.activation!r}; allowed: {', '.join(ACTIVATIONS)}"),
        (cfg.optim.precision in PRECISIONS, f"optim.precision={cfg.optim.precision!r}; allowed: {', '.join(PRECISIONS)}"),
        (cfg.collector.total_frames >= cfg.collector.frames_per_batch,
         f"collector.total_frames={cfg.collector.total_frames}: must be at least one batch "
         f"(collector.frames_per_batch={cfg.collector.frames_per_batch})"),
        (cfg.collector.frames_per_batch % cfg.env.num_envs == 0,
         f"collector.frames_per_batch ({cfg.collector.frames_per_batch}) must be a multiple of env.num_envs ({cfg.env.num_envs})"),
        (round(cfg.collector.frames_per_batch * cfg.optim.updates_per_frame) >= 1,
         f"optim.updates_per_frame={cfg.optim.updates_per_frame} gives no update per batch of "
         f"{cfg.collector.frames_per_batch} frames; it must be at least 1 / collector.frames_per_batch"),
        (cfg.collector.total_frames >= cfg.collector.init_random_frames,
         f"collector.total_frames={cfg.collector.total_frames} is below collector.init_random_frames "
         f"({cfg.collector.init_random_frames}): the updates wait until the buffer holds that many, so the run would "
         "never update; lower collector.init_random_frames or train longer"),
        (cfg.buffer.size >= cfg.buffer.batch_size,
         f"buffer.size ({cfg.buffer.size}) must be at least buffer.batch_size ({cfg.buffer.batch_size})"),
        (cfg.buffer.size >= cfg.collector.init_random_frames,
         f"the replay buffer (buffer.size={cfg.buffer.size}) must hold collector.init_random_frames "
         f"({cfg.collector.init_random_frames}): the updates wait until it holds that many"),
        (cfg.collector.init_random_frames >= cfg.buffer.batch_size,
         f"collector.init_random_frames ({cfg.collector.init_random_frames}) must be at least buffer.batch_size "
         f"({cfg.buffer.batch_size}): the first update samples that many transitions"),
    ])
    return cfg


def check_td3_checkpoint(cfg: DictConfig, checkpoint: dict) -> None:
    """What the agent spec's comparison cannot see on resume: its keys recorded only when on
    (``critic="mlp"`` beside a GGNN actor, ``critic_layer_norm``) turned off now."""
    saved = checkpoint["agent"].get("actor_kwargs", {})
    if checkpoint["agent"].get("model") == "ggnn" and saved.get("critic", "ggnn") != cfg.critic:
        raise ValueError(f"the run's robot and networks cannot change on resume: critic: {saved.get('critic', 'ggnn')!r}, "
                         f"now {cfg.critic!r}")
    if bool(saved.get("critic_layer_norm", False)) != bool(cfg.td3.critic_layer_norm):
        raise ValueError("the run's robot and networks cannot change on resume: td3.critic_layer_norm: "
                         f"{bool(saved.get('critic_layer_norm', False))}, now {bool(cfg.td3.critic_layer_norm)}")
