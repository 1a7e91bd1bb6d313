"""What every recipe's run is made of, beside its algorithm.

* :mod:`gnnpolicy.runs.agent`: a run's robot and networks as plain values (the ``agent`` of a
  checkpoint), built again (:func:`load_run`, :func:`load_policy`), moved to another robot
  (:func:`transfer_policy`, :func:`transfer_critic`), and the env state an exact resume restores.
* :mod:`gnnpolicy.runs.transfer`: a run's zero-shot return on another robot, and the frames
  fine-tuning took to reach a return.
* :mod:`gnnpolicy.runs.hooks`: ``torchrl.trainers.Trainer`` hooks that log training episodes,
  evaluate the policy and keep the best one (``best.pt``), write checkpoints, and hold updates
  back until a replay buffer is filled.
* :mod:`gnnpolicy.runs.logger`: the run's TorchRL logger, trimmed on resume to the checkpoint.
* :mod:`gnnpolicy.runs.finish`: the final evaluation of the last and the best policy, the
  reward-curve figure and ``summary.json``.
"""

from gnnpolicy.runs.agent import (
    CRITIC_RULES,
    Run,
    centipede,
    centipede_mix,
    check_resumable,
    agent_spec,
    build_agent,
    build_env,
    collector_state,
    env_spec,
    env_state,
    load_collector_state,
    load_env_state,
    load_policy,
    load_run,
    to_plain,
    transfer_critic,
    transfer_policy,
)

__all__ = [
    "CRITIC_RULES",
    "Run",
    "centipede",
    "centipede_mix",
    "check_resumable",
    "agent_spec",
    "env_spec",
    "build_env",
    "build_agent",
    "load_run",
    "load_policy",
    "transfer_critic",
    "transfer_policy",
    "env_state",
    "load_env_state",
    "collector_state",
    "load_collector_state",
    "to_plain",
]
