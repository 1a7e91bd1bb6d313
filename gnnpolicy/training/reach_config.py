"""The checks and the derived values of the reaching recipe's config (``recipes/ppo_reach.py``),
written once: the task, the agent spec a checkpoint keeps, and what a training checkpoint holds."""

from __future__ import annotations

from omegaconf import DictConfig

from gnnpolicy.modules.cnn_gn import IMAGE_MODELS, OUTPUT_MODELS, REACH_MODELS

__all__ = ["TASKS", "REACH_RESUME_KEYS", "reach_agent_spec", "prepare_reach_config", "check_reach_checkpoint",
           "reach_run_folder_name"]

#: The reaching tasks by the recipe's name for them.
TASKS = {"planar": "gnnpolicy/PlanarReach-v0", "arm": "gnnpolicy/ArmReach-v0"}

#: What a reaching recipe's training checkpoint holds for an exact resume (image models add the
#: encoder's training state, :func:`check_reach_checkpoint`).
REACH_RESUME_KEYS = ("config", "agent", "actor", "critic", "optimizer", "rng", "env_state", "collector_state", "sampler",
                     "evaluation", "episodes", "frames")


def reach_run_folder_name(cfg: DictConfig) -> str:
    """A new run's default folder: ``runs/ppo_reach/<model>-<task>-s<seed>``."""
    return f"runs/ppo_reach/{cfg.model}-{cfg.env.task}-s{cfg.seed}"


def reach_agent_spec(cfg: DictConfig) -> dict:
    """The task and networks of ``cfg``, as the agent spec that checkpoints keep."""
    kwargs = {"input_models": cfg.policy.input_models, "output": cfg.policy.output, "hidden": cfg.policy.hidden,
              "image_size": None, "image_features": cfg.policy.image_features, "init_log_std": cfg.policy.init_log_std,
              "end_effector_edges": cfg.policy.end_effector_edges}
    return {"env_id": TASKS[cfg.env.task], "normalize": None,
            "env_kwargs": {"image_size": cfg.env.image_size, "pixels": cfg.model in IMAGE_MODELS},
            "model": cfg.model, "actor_kwargs": kwargs, "critic": cfg.model, "critic_kwargs": kwargs}


def check_reach_checkpoint(cfg: DictConfig, checkpoint: dict) -> None:
    """A resumed image model's checkpoint must hold its encoder's training state."""
    if cfg.model in IMAGE_MODELS and not {"encoder_training", "target_head"} <= set(checkpoint):
        raise ValueError(f"{cfg.resume} has no image encoder's training state (encoder_training, target_head): "
                         "it is not a checkpoint of this recipe's image models")


def prepare_reach_config(cfg: DictConfig, argv: list[str]) -> DictConfig:
    """Every check of the reaching recipe's config, before anything is written."""
    counts = {"env.num_envs": cfg.env.num_envs, "env.eval_envs": cfg.env.eval_envs,
              "eval.final_episodes": cfg.eval.final_episodes, "collector.frames_per_batch": cfg.collector.frames_per_batch,
              "optim.minibatch_size": cfg.optim.minibatch_size, "optim.epochs": cfg.optim.epochs,
              "encoder.minibatch_size": cfg.encoder.minibatch_size, "eval.interval": cfg.eval.interval,
              "logger.checkpoint_interval": cfg.logger.checkpoint_interval}
    for key, value in counts.items():
        if value < 1:
            raise ValueError(f"{key}={value}: must be at least 1")
    checks = [
        (cfg.model in REACH_MODELS, f"model={cfg.model!r}; allowed: {', '.join(REACH_MODELS)}"),
        (cfg.env.task in TASKS, f"env.task={cfg.env.task!r}; allowed: {', '.join(TASKS)}"),
        (cfg.policy.output in OUTPUT_MODELS, f"policy.output={cfg.policy.output!r}; allowed: {', '.join(OUTPUT_MODELS)}"),
        (cfg.policy.output == "pooled" or cfg.model in ("cnn-gn", "gn"),
         f"policy.output={cfg.policy.output!r} is an ablation of the graph models (cnn-gn, gn), not of {cfg.model}"),
        (cfg.collector.total_frames >= cfg.collector.frames_per_batch,
         f"collector.total_frames={cfg.collector.total_frames}: must be at least one batch "
         f"(collector.frames_per_batch={cfg.collector.frames_per_batch})"),
        (cfg.collector.frames_per_batch % cfg.env.num_envs == 0,
         f"collector.frames_per_batch ({cfg.collector.frames_per_batch}) must be a multiple of env.num_envs "
         f"({cfg.env.num_envs})"),
        (cfg.collector.frames_per_batch % cfg.optim.minibatch_size == 0,
         f"collector.frames_per_batch ({cfg.collector.frames_per_batch}) must be a multiple of optim.minibatch_size "
         f"({cfg.optim.minibatch_size})"),
        (cfg.loss.reward_scale > 0, f"loss.reward_scale={cfg.loss.reward_scale}: must be positive"),
        (0 < cfg.loss.gamma <= 1 and 0 <= cfg.loss.gae_lambda <= 1,
         f"loss.gamma={cfg.loss.gamma} must be in (0, 1] and loss.gae_lambda={cfg.loss.gae_lambda} in [0, 1]"),
        (cfg.loss.clip_epsilon > 0 and cfg.optim.lr > 0 and cfg.optim.max_grad_norm > 0 and cfg.encoder.lr > 0,
         f"loss.clip_epsilon={cfg.loss.clip_epsilon}, optim.lr={cfg.optim.lr}, optim.max_grad_norm="
         f"{cfg.optim.max_grad_norm} and encoder.lr={cfg.encoder.lr} must be positive"),
        (cfg.encoder.epochs >= 0, f"encoder.epochs={cfg.encoder.epochs}: must be at least 0"),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(message)
    return cfg
