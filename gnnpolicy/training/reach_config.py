"""The checks and the derived values of the reaching recipe's config (``recipes/ppo_reach.py``),
written once: the task, the agent spec a checkpoint keeps, and what a training checkpoint holds."""

from __future__ import annotations

from omegaconf import DictConfig

from gnnpolicy.modules.cnn_gn import IMAGE_MODELS, OUTPUT_MODELS, REACH_MODELS
from gnnpolicy.training.config import check_all, check_counts, ppo_checks
from gnnpolicy.training.precision import PRECISIONS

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
    check_counts(cfg, ("env.num_envs", "env.eval_envs", "eval.final_episodes", "eval.max_steps", "collector.frames_per_batch",
                       "optim.minibatch_size", "optim.epochs", "encoder.minibatch_size", "eval.interval",
                       "logger.checkpoint_interval"))
    check_all(ppo_checks(cfg) + [
        (cfg.model in REACH_MODELS, f"model={cfg.model!r}; allowed: {', '.join(REACH_MODELS)}"),
        (cfg.env.task in TASKS, f"env.task={cfg.env.task!r}; allowed: {', '.join(TASKS)}"),
        (cfg.policy.output in OUTPUT_MODELS, f"policy.output={cfg.policy.output!r}; allowed: {', '.join(OUTPUT_MODELS)}"),
        (cfg.policy.output == "pooled" or cfg.model in ("cnn-gn", "gn"),
         f"policy.output={cfg.policy.output!r} is an ablation of the graph models (cnn-gn, gn), not of {cfg.model}"),
        (cfg.encoder.lr > 0, f"encoder.lr={cfg.encoder.lr}: must be positive"),
        (cfg.encoder.epochs >= 0, f"encoder.epochs={cfg.encoder.epochs}: must be at least 0"),
        (cfg.optim.precision in PRECISIONS, f"optim.precision={cfg.optim.precision!r}; allowed: {', '.join(PRECISIONS)}"),
        (cfg.model not in IMAGE_MODELS or cfg.env.image_size >= 16,
         f"env.image_size={cfg.env.image_size}: the image encoder's two 5x5 convolutions and poolings need at least 16 pixels"),
        (cfg.env.threads >= 0, f"env.threads={cfg.env.threads}: 0 (one per core) or more"),
    ])
    return cfg
