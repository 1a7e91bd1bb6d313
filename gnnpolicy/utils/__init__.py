"""Run utilities: key=value configs, atomic checkpoints, evaluation, logs, reward curves."""

from gnnpolicy.utils.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from gnnpolicy.utils.config import config_help, field_docs, flat_keys, parse_overrides
from gnnpolicy.utils.evaluation import evaluate
from gnnpolicy.utils.logs import drop_scalars_after
from gnnpolicy.utils.plotting import plot_reward_curves

__all__ = [
    "config_help",
    "drop_scalars_after",
    "field_docs",
    "evaluate",
    "flat_keys",
    "load_checkpoint",
    "parse_overrides",
    "plot_reward_curves",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
]
