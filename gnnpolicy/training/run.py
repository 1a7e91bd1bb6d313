"""The start and the end of a recipe's run: its config with the overrides given now (a resumed
run's own config underneath), every check before anything is written, the checkpoint to resume,
the run folder and the device; and the exit status that tells a run stopped by a signal
(TorchRL's ``torchrl.checkpoint.StopOnSignal`` in the recipes' loops) from a finished one."""

from __future__ import annotations

import signal
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.checkpoint import StopOnSignal
from tqdm import tqdm

from gnnpolicy.training.agent import check_resumable
from gnnpolicy.training.checkpoint import load_checkpoint
from gnnpolicy.training.config import CHECK_FLAG, exit_if_checked, is_refusal, parse_overrides, refusing
from gnnpolicy.training.guard import NonFiniteError, check_finite, check_finite_batch, first_non_finite
from gnnpolicy.training.logger import check_video, log_scalars
from gnnpolicy.training.run_dir import check_logger, new_run_dir, resolve_device, resumed_run_dir

__all__ = ["CollectorFailed", "RunStart", "start_run", "changed_keys", "TrainingLoop", "dead_workers", "exit_status", "run_command"]


@dataclass
class RunStart:
    """What a recipe's run starts from: ``cfg`` (typed by the recipe's config dataclass),
    ``dir`` (the run folder, not created yet), ``checkpoint`` (the training state a resumed run
    goes on from, or ``None``) and ``device``."""

    cfg: DictConfig
    dir: Path
    checkpoint: dict | None
    device: torch.device

    @property
    def frames(self) -> int:
        """The frames the run has already trained on (0 for a new run)."""
        return 0 if self.checkpoint is None else int(self.checkpoint["frames"])


def start_run(config: type, argv: Sequence[str], *, algorithm: str, resume_keys: Sequence[str],
              prepare: Callable[[DictConfig, list[str]], DictConfig], agent: Callable[[DictConfig], dict],
              run_dir: Callable[[DictConfig], str],
              check_checkpoint: Callable[[DictConfig, dict], None] | None = None) -> RunStart:
    """Parse ``argv`` (``key=value`` overrides of the dataclass ``config``) and check everything
    before anything is written.

    With ``resume=RUN`` the run goes on with its own saved config, the overrides given now on
    top; the checkpoint must be a training state of this ``algorithm`` holding ``resume_keys``,
    and its robot and networks (``agent(cfg)``) must not change. ``prepare(cfg, argv)`` is the
    recipe's own checks, returning the config to run (it may fill in defaults that depend on
    other keys); ``check_checkpoint(cfg, checkpoint)`` its checks of a checkpoint to resume. A new
    run's folder is ``logger.dir`` or ``run_dir(cfg)`` and must be empty. With ``--check`` in
    ``argv`` it prints the config that would run and exits with 0 once every check has passed.
    """
    with refusing():  # every check: a command prints its one line
        given, argv = list(argv), [arg for arg in argv if arg != CHECK_FLAG]
        cfg = parse_overrides(config, argv)
        checkpoint = None
        if cfg.resume and any(arg.startswith("logger.dir=") for arg in argv):
            raise ValueError(f"resume={cfg.resume} logger.dir={cfg.logger.dir}: a resumed run goes on in its own folder; "
                             "give one of them (copy the run folder to continue it elsewhere)")
        if cfg.resume:
            checkpoint = load_checkpoint(cfg.resume)
            _check_training_state(checkpoint, cfg.resume, algorithm, resume_keys)
            bad = first_non_finite(checkpoint)  # before anything is checked against it, loaded or written
            if bad is not None:
                raise NonFiniteError(f"the checkpoint's {bad} has non-finite entries: the run cannot go on from it; start it "
                                     "again (or from a copy of an earlier checkpoint)")
            cfg = OmegaConf.merge(parse_overrides(config, []), checkpoint["config"], OmegaConf.from_dotlist(argv))
            copies = OmegaConf.select(OmegaConf.create(checkpoint["config"]), "env.num_envs")
            if copies is not None and copies != cfg.env.num_envs:  # the envs' physics are saved copy by copy
                raise ValueError(f"env.num_envs cannot change on resume: the run steps {copies} envs, whose physics and "
                                 f"episodes its checkpoint holds (env.num_envs={cfg.env.num_envs} was given)")
        cfg = prepare(cfg, argv)
        total, batch = cfg.collector.total_frames, cfg.collector.frames_per_batch
        trained = -(-total // batch) * batch  # the collector collects whole batches
        if trained != total and any(arg.startswith("collector.total_frames=") for arg in argv):  # said when given
            print(f"collector.total_frames={total} is not a multiple of collector.frames_per_batch={batch}: the run "
                  f"trains {trained} frames ({trained // batch} batches)", flush=True)
        if checkpoint is not None and check_checkpoint is not None:
            check_checkpoint(cfg, checkpoint)
        check_logger(cfg.logger.backend)
        if cfg.eval.video:
            check_video(cfg.logger.backend)
        device = resolve_device(cfg.device)
        if checkpoint is not None:
            folder = resumed_run_dir(cfg.resume)
            check_resumable(checkpoint, agent(cfg), trained, finished=(folder / "summary.json").exists())
            cfg.logger.dir = str(folder)  # where it runs now (a moved or copied run's saved one is where it was)
            planned = OmegaConf.select(OmegaConf.create(checkpoint["config"]), "collector.total_frames")
            if planned is not None and planned != total:  # said: a resume that changes where the run ends
                print(f"resumed at {checkpoint['frames']} frames: the run now ends at {trained} frames "
                      f"(collector.total_frames={total}; it was {planned})", flush=True)
            changed = changed_keys(checkpoint["config"], cfg, ignore=("resume", "collector.total_frames", "logger.dir"))
            if changed:  # said: what else the overrides change from here on (a discount, a noise, ...)
                print(f"resumed with {'; '.join(changed)}", flush=True)
        else:
            folder = new_run_dir(cfg.logger.dir or run_dir(cfg))
        exit_if_checked(given, cfg, f"{'resume' if checkpoint is not None else 'start'} {folder}")
    return RunStart(cfg, folder, checkpoint, device)


def _check_training_state(checkpoint: dict, path: str, algorithm: str, keys: Sequence[str]) -> None:
    if "eval_return_mean" in checkpoint and "optimizer" not in checkpoint and "stepper" not in checkpoint:
        raise ValueError(f"{path} holds a policy (best.pt), not a training state: resume the run folder, "
                         "or load the policy with gnnpolicy.load_run(run_dir, checkpoint='best.pt')")
    saved = (checkpoint.get("agent") or {}).get("algorithm", "ppo")
    if saved != algorithm:
        raise ValueError(f"{path} is a {saved.upper()} run; this recipe trains {algorithm.upper()} and resumes "
                         f"{algorithm.upper()} runs only")
    missing = [key for key in keys if key not in checkpoint]
    if missing:
        raise ValueError(f"{path} was written by an older version of this recipe (it has no {missing}) "
                         "and cannot be resumed; start a new run")


class CollectorFailed(RuntimeError):
    """The collector (one of its worker processes, a remote worker) failed during a run."""


def dead_workers(collector) -> list[str]:
    """The worker processes of a multi-process collector (TorchRL's ``procs``) that have ended, as
    ``"<index> (exit code <code>)"``; empty for a one-process or distributed collector."""
    dead = []
    for index, proc in enumerate(getattr(collector, "procs", ())):
        try:
            code = proc.exitcode
        except ValueError:  # closed by TorchRL after it stopped the process
            continue
        if code is not None:
            dead.append(f"{index} (exit code {code})")
    return dead


def _ended(dead: list[str]) -> str:
    return f"worker process {', '.join(dead)} ended"


class StopRequest(StopOnSignal):
    """TorchRL's ``StopOnSignal`` (the first SIGINT or SIGTERM asks for a stop at the next batch's
    end, a second one interrupts), except that a SIGTERM repeated within ``grace_seconds`` of the
    first is the same request: a scheduler signals every process of a job, and a recipe run by a
    study or the transfer recipe receives it from the scheduler and, passed on, from its parent."""

    def __init__(self, grace_seconds: float = 5.0) -> None:
        super().__init__()
        self.grace_seconds, self._first_at = grace_seconds, None

    def __call__(self, signal_number: int, frame) -> None:
        repeated = self.signal_name == "SIGTERM" and signal_number == signal.SIGTERM
        if repeated and time.monotonic() - self._first_at < self.grace_seconds:
            return
        if self.signal_name is None:
            self._first_at = time.monotonic()
        super().__call__(signal_number, frame)


class TrainingLoop:
    """What every recipe's loop does around its algorithm, the same in each: inside ``with loop:``
    SIGINT and SIGTERM request a stop (TorchRL's ``StopOnSignal``) instead of ending the process;
    :meth:`batches` iterates the collector (nothing for a run resumed after its last batch);
    :meth:`end_of_batch` after a batch's updates hands the collector the new weights, evaluates
    when an interval has passed (``best.pt``), writes the checkpoint when one is due (always on the
    last batch and on a stop request), moves the progress bar, and says whether to stop. Leaving
    the block closes the progress bar, the collector and ``closing`` (the envs), however the run
    ends; :attr:`stopped` and :meth:`stopped_summary` tell a stopped run from a finished one."""

    def __init__(self, collector, *, evaluation, checkpointer, logger, frames: int, total_frames: int,
                 closing: Iterable = ()) -> None:
        self.collector, self.evaluation, self.checkpointer, self.logger = collector, evaluation, checkpointer, logger
        self.frames, self.total_frames, self.closing = frames, total_frames, tuple(closing)
        self.stop, self.stopped, self.progress = StopRequest(), False, None

    def __enter__(self) -> "TrainingLoop":
        self.progress = tqdm(total=self.total_frames, initial=self.frames)
        self.checkpointer.start(self.frames)
        self.stop.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.stop.__exit__(*exc)
            self.progress.close()
        finally:
            self.collector.shutdown()
            for env in self.closing:
                env.close()

    def batches(self):
        """The collector's batches, each checked finite (:func:`~gnnpolicy.training.guard.check_finite_batch`),
        or none when the run already has its frames (it only finishes). A collector that fails (a
        worker that died: TorchRL's collectors notice within seconds) raises :class:`CollectorFailed`,
        saying that the last checkpoint is intact."""
        if self.frames >= self.total_frames:
            return
        batches = iter(self.collector)
        while True:
            try:
                batch = next(batches)
            except StopIteration:
                return
            except RuntimeError as err:  # a worker process or a remote worker failed (an env's own error passes as it is)
                raise self._failed(str(err)) from err
            except ValueError as err:  # TorchRL, stopping the other workers after one died, may fail to close one
                dead = dead_workers(self.collector)
                if not dead:
                    raise
                raise self._failed(_ended(dead)) from err
            check_finite_batch(batch, frames=self.frames + batch.numel())  # before the recipe reads or logs it
            yield batch

    def _failed(self, reason: str) -> CollectorFailed:
        saved = self.checkpointer.path.exists()
        return CollectorFailed(
            f"collecting failed after {self.frames} frames (a collector worker may have died): {reason}. " + (
                f"The last checkpoint ({self.checkpointer.path}) is intact: continue with "
                f"resume={self.checkpointer.path.parent}" if saved else
                "The run stopped before its first checkpoint: start it again"))

    def end_of_batch(self, frames: int) -> bool:
        """After a batch's updates, at ``frames``: weights, evaluation, checkpoint, progress; whether to stop.
        A worker process found dead raises :class:`CollectorFailed` before the weights are sent, as
        TorchRL's weight sync would wait ``WEIGHT_SYNC_TIMEOUT`` seconds for the dead worker's answer."""
        self.stopped = self.stop.requested  # read once: the batch saved is the batch the loop stops after
        if not self.stopped:  # a stopping run sends no weights: its workers are shut down next
            dead = dead_workers(self.collector)
            if dead:
                raise self._failed(_ended(dead))
            self.collector.update_policy_weights_()
        evaluated = self.evaluation.maybe(frames)
        check_finite(evaluated or {}, frames=frames)  # before it is logged or checkpointed
        log_scalars(self.logger, evaluated, frames)
        self.stopped = self.stopped or self.stop.requested  # a signal during the evaluation stops here too
        self.checkpointer.save_if_due(frames, last=frames >= self.total_frames or self.stopped)
        self.progress.update(frames - self.frames)
        self.frames = frames
        if evaluated:
            self.progress.set_description(f"eval/return_mean {evaluated['eval/return_mean']:.1f}")
        return self.stopped

    def stopped_summary(self, run_dir) -> dict | None:
        """``{"frames", "stopped"}`` (and the command that continues the run, printed) if a signal
        stopped the run, its last batch checkpointed; ``None`` for a run that went to its end. Call it
        once, after the loop: signals are no longer caught after it."""
        self.stopped = self.stopped or self.stop.requested  # a signal after the last batch's check
        self.stop.__exit__(None, None, None)  # from here on (the final evaluation) a signal ends the process
        self.progress.close()
        if not self.stopped:
            return None
        reason = f"received {self.stop.signal_name}"
        print(f"stopped ({reason}) at {self.frames} frames; continue with resume={run_dir}", flush=True)
        return {"frames": self.frames, "stopped": reason}


def exit_status(summary: dict) -> int:
    """The process's exit status for a recipe's summary: 0 for a finished run, 128 + the signal
    for one stopped by a signal (130 for SIGINT, 143 for SIGTERM), as shells report it."""
    stopped = summary.get("stopped")
    if not stopped:
        return 0
    name = str(stopped).split()[-1]
    return 128 + int(getattr(signal.Signals, name, signal.SIGTERM))


def changed_keys(saved: dict, cfg: DictConfig, ignore: Sequence[str] = ()) -> list[str]:
    """``key: old -> new`` for each key of the saved config whose value ``cfg`` changes (a resume's
    overrides), ``ignore``d keys left out.

    Example:
        >>> changed_keys({"td3": {"gamma": 0.99, "tau": 0.005}}, OmegaConf.create({"td3": {"gamma": 0.9, "tau": 0.005}}))
        ['td3.gamma: 0.99 -> 0.9']
    """
    def leaves(tree, prefix=""):
        for key, value in tree.items():
            if isinstance(value, dict):
                yield from leaves(value, f"{prefix}{key}.")
            else:
                yield f"{prefix}{key}", value

    now = dict(leaves(OmegaConf.to_container(cfg, resolve=True)))
    return [f"{key}: {old!r} -> {now[key]!r}" for key, old in leaves(saved)
            if key in now and key not in ignore and now[key] != old]


def run_command(main: Callable[[], dict]) -> int:
    """A recipe's command: the exit status of ``main()``'s summary (:func:`exit_status`). An
    input it refuses before anything is written (raised inside
    :func:`~gnnpolicy.training.config.refusing`: every check of :func:`start_run`) prints its
    last line alone, ``ValueError: <what was wrong and what is allowed>``, and exits 1; any other
    error keeps its traceback."""
    try:
        return exit_status(main())
    except Exception as err:
        if not is_refusal(err):
            raise
        print("".join(traceback.format_exception_only(err)).rstrip(), file=sys.stderr)
        return 1
