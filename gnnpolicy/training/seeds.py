"""The seeds of a run's envs, all from the run's ``seed``, so that no two envs of one run (or of
the runs of consecutive seeds) share episodes: training ``seed``, evaluation during training
``seed + EVAL``, the final evaluation ``seed + FINAL``, the video ``seed + VIDEO``, zero-shot and
held-out evaluations ``seed + HELD_OUT``, collector worker ``k`` ``seed + WORKER * (k + 1)``."""

from __future__ import annotations

__all__ = ["EVAL", "FINAL", "VIDEO", "HELD_OUT", "WORKER", "worker_seed"]

EVAL = 10_000
FINAL = 20_000
VIDEO = 30_000
HELD_OUT = 40_000
WORKER = 100_003  # a prime: worker k's seeds never meet the offsets above for any run seed below it


def worker_seed(seed: int, k: int) -> int:
    """The seed of collector worker ``k``'s envs."""
    return seed + WORKER * (k + 1)
