"""Run utilities: key=value configs, start-up checks, atomic checkpoints, evaluation, gradient steps, logs, reward curves."""

from gnnpolicy.utils.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from gnnpolicy.utils.config import config_help, field_docs, flat_keys, parse_overrides
from gnnpolicy.utils.evaluation import evaluate, evaluate_episodes
from gnnpolicy.utils.logs import drop_scalars_after
from gnnpolicy.utils.plotting import plot_reward_curves
from gnnpolicy.utils.update import GradientStep
from gnnpolicy.utils.setup import (
    LOGGER_PACKAGES,
    check_logger,
    import_recipe,
    new_run_dir,
    resolve_device,
    resumed_run_dir,
)

__all__ = [
    "GradientStep",
    "LOGGER_PACKAGES",
    "check_logger",
    "import_recipe",
    "new_run_dir",
    "resolve_device",
    "resumed_run_dir",
    "config_help",
    "drop_scalars_after",
    "field_docs",
    "evaluate",
    "evaluate_episodes",
    "flat_keys",
    "load_checkpoint",
    "parse_overrides",
    "plot_reward_curves",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
]
