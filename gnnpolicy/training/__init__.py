"""What every recipe's run is made of, beside its algorithm: the layer above the losses.

* :mod:`~gnnpolicy.training.agent`: a run's robot and networks as plain values (the ``agent`` of a
  checkpoint), built again (:func:`load_run`, :func:`load_policy`), moved to another robot
  (:func:`transfer_policy`, :func:`transfer_critic`), and the env state an exact resume restores.
* :mod:`~gnnpolicy.training.collectors`: TorchRL collectors for gnnpolicy's envs, one process or many.
* :mod:`~gnnpolicy.training.gradient_step`: one optimiser step of a loss, compiled or eager.
* :mod:`~gnnpolicy.training.ppo`, :mod:`~gnnpolicy.training.td3`, :mod:`~gnnpolicy.training.reach_encoder`:
  the algorithms' parts for a recipe's loop (schedules, an iteration's statistics and KL stop,
  the TD3 update, the image encoder's own training).
* :mod:`~gnnpolicy.training.ppo_config`, :mod:`~gnnpolicy.training.td3_config`,
  :mod:`~gnnpolicy.training.reach_config`, :mod:`~gnnpolicy.training.run`: each recipe's checks,
  written once, and the start of a run (config, resume, folder, device).
* :mod:`~gnnpolicy.training.hooks`: what a loop uses beside its algorithm (episode logs, the
  evaluation with ``best.pt``, checkpoints), each also a ``torchrl.trainers.Trainer`` hook, and
  for TD3 on a Trainer the replay buffer's fill and warm-up.
* :mod:`~gnnpolicy.training.guard`: a run stops at a non-finite loss or parameter.
* :mod:`~gnnpolicy.training.evaluation`, :mod:`~gnnpolicy.training.zero_shot`: deterministic
  episodes, on the robot trained on or another.
* :mod:`~gnnpolicy.training.checkpoint`, :mod:`~gnnpolicy.training.run_dir`,
  :mod:`~gnnpolicy.training.config`: atomic weights-only files, the run folder and the start-up
  checks, ``key=value`` configs.
* :mod:`~gnnpolicy.training.logger`, :mod:`~gnnpolicy.training.scalars`,
  :mod:`~gnnpolicy.training.plotting`, :mod:`~gnnpolicy.training.video`,
  :mod:`~gnnpolicy.training.finish`: the run's TorchRL logger, trimmed on resume, the reward
  curves, the video, the final evaluation and ``summary.json``.
"""

from gnnpolicy.training.agent import (
    CRITIC_RULES,
    Run,
    agent_spec,
    build_agent,
    build_env,
    centipede,
    centipede_mix,
    check_resumable,
    collector_state,
    env_spec,
    env_state,
    load_collector_state,
    load_env_state,
    load_policy,
    load_run,
    load_source_weights,
    to_plain,
    transfer_critic,
    transfer_policy,
)
from gnnpolicy.training.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from gnnpolicy.training.config import config_help, field_docs, flat_keys, parse_overrides
from gnnpolicy.training.evaluation import evaluate, evaluate_episodes, return_horizon
from gnnpolicy.training.gradient_step import GradientStep
from gnnpolicy.training.plotting import plot_reward_curves
from gnnpolicy.training.run_dir import (
    LOGGER_PACKAGES,
    check_logger,
    import_recipe,
    new_run_dir,
    resolve_device,
    resumed_run_dir,
)
from gnnpolicy.training.scalars import drop_scalars_after

__all__ = [
    "CRITIC_RULES",
    "Run",
    "agent_spec",
    "build_agent",
    "build_env",
    "centipede",
    "centipede_mix",
    "check_resumable",
    "collector_state",
    "env_spec",
    "env_state",
    "load_collector_state",
    "load_env_state",
    "load_policy",
    "load_run",
    "load_source_weights",
    "to_plain",
    "transfer_critic",
    "transfer_policy",
    "load_checkpoint",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
    "config_help",
    "field_docs",
    "flat_keys",
    "parse_overrides",
    "evaluate",
    "evaluate_episodes",
    "return_horizon",
    "GradientStep",
    "plot_reward_curves",
    "LOGGER_PACKAGES",
    "check_logger",
    "import_recipe",
    "new_run_dir",
    "resolve_device",
    "resumed_run_dir",
    "drop_scalars_after",
]
