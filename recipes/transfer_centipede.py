"""Morphology transfer: a trained Centipede policy on another Centipede, zero-shot, then fine-tuned with PPO.

Rusinov's experiments 2 and 3 and NerveNet's Figure 4a: a policy of `recipes/ppo_centipede.py`
moves without weight surgery to another size or to disabled legs (a GGNN's weights are per node
type; an MLP moves by NerveNet's MLPAA rule: the weights of inputs and outputs the source lacked
start at zero; the normaliser's statistics carry over by node name, a new node taking its type's
mean; docs/transfer.md; its results: docs/results.md, "Zero-shot from Centipede-6"). Every key of
`Config` below is a `key=value` override; `--help` lists
them with their defaults:

    python recipes/transfer_centipede.py checkpoint=runs/ppo_centipede/ggnn-mlp-critic-Centipede-6-s0 env.legs=8
    python recipes/transfer_centipede.py checkpoint=RUN env.legs=8 env.disabled=true   # disability transfer
    python recipes/transfer_centipede.py checkpoint=RUN env.legs=10 finetune.frames=0  # zero-shot only
    python recipes/transfer_centipede.py resume=runs/transfer_centipede/ggnn-Centipede-6-to-Centipede-8-s0

First the zero-shot evaluation: `zero_shot.episodes` deterministic episodes (100, as NerveNet)
on the target robot (with `zero_shot.source=true`, the same on the source's own robot, for the
share that carries over). Then, unless `finetune.frames=0`, PPO fine-tuning on the target robot
from the transferred networks: `recipes/ppo_centipede.py` with `init=`, run as a child process
(`collector.*`, `loss.*` and `optim.*` are its keys, passed on, and it checks them before the
zero-shot evaluation starts; the source's networks, normalisation and losses unless given now; an
MLP critic moved by MLPAA or started fresh: `finetune.critic`), evaluating every `eval.interval`
frames. From scratch on the target is the PPO recipe itself (`env.legs=8`).

Writes into the run folder (logger.dir; default runs/transfer_centipede/<model>-<source>-to-<target>-s<seed>):
zero_shot.json (each episode's return, length and whether it ended by termination, a fall), logs/
(the zero-shot scalars `zero_shot/*` and `zero_shot_source/*` through the logger, and with
`eval.video=true` an MP4 of one zero-shot episode on the target), the fine-tuning run in finetune/
(as the PPO recipe writes it: logs, checkpoints, best.pt, its summary.json and reward curve, its
video of the fine-tuned policy), summary.json: the zero-shot return (mean, std, episodes, the
falls as `terminated_episodes`, `length_mean`), the fine-tuned policy's final evaluation and curve, and `frames_to_target`, the
fine-tuning frames until an evaluation first reached `finetune.target_return` (0 when the
zero-shot return did; null when none did), and reward_curve.png (the zero-shot return at frame 0,
then the fine-tuning's evaluations). Resuming (resume=RUN) continues the fine-tuning from
its checkpoint (the PPO recipe's exact resume); the zero-shot result is kept.
"""

from __future__ import annotations

from gnnpolicy.process import set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import json
import shutil
import tempfile
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict

from omegaconf import OmegaConf

from gnnpolicy.training import CRITIC_RULES, centipede, load_run
from gnnpolicy.training.config import CHECK_FLAG, check_counts, exit_if_checked, refusing, EvalConfig as SharedEvalConfig, LoggerConfig as SharedLoggerConfig
from gnnpolicy.training import seeds
from gnnpolicy.training.run import run_command
from gnnpolicy.training.launch import STOPPED_STATUSES, RecipeFailed, RecipeRefused, check_recipe, run_recipe
from gnnpolicy.training.logger import check_video, close_logger, make_logger
from gnnpolicy.training.scalars import strict_json
from gnnpolicy.training.zero_shot import frames_to_reach, robot_spec, zero_shot, zero_shot_video
from gnnpolicy.training import check_logger, new_run_dir, parse_overrides, plot_reward_curves, resumed_run_dir

#: The fine-tuning is this recipe's run, started as a child process (``init=`` the source).
PPO_RECIPE = Path(__file__).with_name("ppo_centipede.py")


# ----------------------------------------------------------------------------- config
@dataclass
class EnvConfig:
    legs: int = 8  # the target robot's number of legs, any integer >= 4
    disabled: bool = False  # the target is a CpCentipede: its two back legs' motors removed
    normalize: str = ""  # the source's (empty) | element | node_type | none: must be the source's (its weights need it)
    num_envs: int = 32  # robots stepped together while fine-tuning
    eval_envs: int = 5  # episodes of each evaluation while fine-tuning


@dataclass
class ZeroShotConfig:
    episodes: int = 100  # deterministic episodes of the zero-shot evaluation (NerveNet: 100)
    max_steps: int = 1000  # steps per episode
    source: bool = False  # also evaluate the policy on its own robot, on as many episodes


@dataclass
class FinetuneConfig:
    frames: int = 1_000_000  # PPO frames of fine-tuning on the target (0: the zero-shot evaluation only)
    target_return: float = 2000.0  # frames_to_target: the frames until an evaluation reaches this return
    critic: str = "fresh"  # an MLP critic for the target: fresh (untrained; fine-tuned better, docs/transfer.md) | mlpaa (NerveNet's rule)


@dataclass
class EvalConfig(SharedEvalConfig):
    interval: int = 20_000  # frames between deterministic evaluations while fine-tuning (frames_to_target's resolution)
    video: bool = False  # MP4s of one deterministic episode, zero-shot (logs/videos) and fine-tuned (finetune/logs/videos); needs the video extra


@dataclass
class LoggerConfig(SharedLoggerConfig):
    dir: str = ""  # the run folder; default: runs/transfer_centipede/<model>-<source>-to-<target>-s<seed>
    checkpoint_interval: int = 50_000  # frames between fine-tuning checkpoints (a kill loses at most this)


@dataclass
class Config:
    checkpoint: str = ""  # the source: a run folder of recipes/ppo_centipede.py (its checkpoint.pt) or a checkpoint file (best.pt)
    seed: int = 0  # seeds the evaluation episodes and the fine-tuning
    device: str = "auto"  # where the networks run: auto | cpu | cuda
    resume: str = ""  # a transfer run folder whose fine-tuning to continue
    env: EnvConfig = field(default_factory=EnvConfig)
    zero_shot: ZeroShotConfig = field(default_factory=ZeroShotConfig)
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    collector: Dict[str, Any] = field(default_factory=dict)  # recipes/ppo_centipede.py's collector keys for the fine-tuning (its total_frames: finetune.frames)
    loss: Dict[str, Any] = field(default_factory=dict)  # recipes/ppo_centipede.py's loss keys; those not given are the source's (its critic learnt that value scale)
    optim: Dict[str, Any] = field(default_factory=lambda: {"lr": 1e-4})  # recipes/ppo_centipede.py's optim keys; lr 1e-4, not its 3e-4, at which policies that already walked fell back (docs/transfer.md)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)


def load_config(argv):
    """The config and, for resume=RUN, the run folder; the recipe's own checks, before anything is written."""
    cfg = parse_overrides(Config, argv)
    if cfg.resume:
        run_dir = resumed_run_dir(cfg.resume)
        if not (run_dir / "zero_shot.json").exists():
            raise ValueError(f"{run_dir} holds no zero_shot.json: it is not a transfer run (or it stopped before its "
                             "zero-shot evaluation ended); start it again")
        saved = json.loads((run_dir / "zero_shot.json").read_text())["config"]
        cfg = OmegaConf.merge(parse_overrides(Config, []), saved,
                              OmegaConf.from_dotlist([arg for arg in argv if arg != CHECK_FLAG]))
        if (run_dir / "summary.json").exists():
            done = json.loads((run_dir / "summary.json").read_text())["finetune_frames"]
            if cfg.finetune.frames <= done:
                raise ValueError(f"{run_dir} is finished ({done} fine-tuning frames); pass finetune.frames=N with "
                                 f"N > {done} to fine-tune it further")
    else:
        run_dir = None
        if not cfg.checkpoint:
            raise ValueError("checkpoint=RUN is required: the run folder (or checkpoint file) of the policy to transfer")
    check_counts(cfg, ("zero_shot.episodes", "zero_shot.max_steps", "env.num_envs", "env.eval_envs", "eval.interval",
                       "eval.max_steps", "eval.final_episodes", "logger.checkpoint_interval"))
    checks = [
        (cfg.env.legs >= 4, f"env.legs={cfg.env.legs}: the target Centipede has 4 legs or more"),
        (cfg.finetune.frames >= 0, f"finetune.frames={cfg.finetune.frames}: 0 or more"),
        (cfg.finetune.critic in CRITIC_RULES, f"finetune.critic={cfg.finetune.critic!r}; allowed: {', '.join(CRITIC_RULES)}"),
        ("total_frames" not in cfg.collector, "collector.total_frames: the fine-tuning's frames are finetune.frames"),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(message)
    check_logger(cfg.logger.backend)
    if cfg.eval.video:
        check_video(cfg.logger.backend)
    return cfg, run_dir


def log_zero_shot(logger, result: dict) -> None:
    """The zero-shot returns, falls and mean lengths as scalars at step 0: ``zero_shot/*`` on the
    target, ``zero_shot_source/*`` on the source's robot (``*_<robot>`` for each of several)."""
    own = result.get("source_zero_shot")
    entries = [("zero_shot", "", result["zero_shot"])]
    if own is not None:
        several = "return_mean" not in own
        entries += [("zero_shot_source", f"_{name}" if several else "", value)
                    for name, value in (own.items() if several else [("", own)])]
    for section, suffix, value in entries:
        for key, name in (("return_mean", "return_mean"), ("return_std", "return_std"),
                          ("terminated_episodes", "falls"), ("length_mean", "length_mean")):
            logger.log_scalar(f"{section}/{name}{suffix}", float(value[key]), step=0)


def check_finetuning(overrides: list[str]) -> None:
    """The PPO recipe's check of the fine-tuning's overrides, its refusal in this recipe's keys
    (the fine-tuning's ``collector.total_frames`` is ``finetune.frames`` here)."""
    try:
        check_recipe(PPO_RECIPE, overrides)
    except RecipeRefused as err:
        raise ValueError(f"the fine-tuning: {err.message.replace('collector.total_frames=', 'finetune.frames=')}") from None


def finetune_finished(cfg, run_dir: Path) -> bool:
    summary = run_dir / "finetune" / "summary.json"
    return summary.exists() and json.loads(summary.read_text())["frames"] >= cfg.finetune.frames


def resumes_finetuning(run_dir: Path) -> bool:
    """Whether the fine-tuning goes on from its checkpoint (it stopped after one)."""
    return (run_dir / "finetune" / "checkpoint.pt").exists()


def finetune_command(cfg, run_dir: Path, argv: list[str]) -> list[str]:
    """The PPO recipe's overrides for the fine-tuning: a new run, or the stopped one resumed with
    the shared keys given now."""
    if not resumes_finetuning(run_dir):
        return finetune_overrides(cfg, run_dir)
    shared = ("loss.", "optim.", "eval.", "collector.", "logger.backend", "logger.checkpoint_interval")
    return [f"resume={run_dir / 'finetune'}", f"collector.total_frames={cfg.finetune.frames}",
            *[arg for arg in argv if arg.startswith(shared)]]


def finetune_overrides(cfg, run_dir: Path) -> list[str]:
    """The PPO recipe's overrides for the fine-tuning run: ``init=`` the source, on the target
    robot, with this run's sections passed on."""
    sections = {"loss": cfg.loss, "optim": cfg.optim, "eval": cfg.eval, "collector": cfg.collector}
    args = [f"{section}.{key}={'null' if value is None else value}" for section, values in sections.items()
            for key, value in OmegaConf.to_container(values).items()]
    args += [f"env.{key}={cfg.env[key]}" for key in ("legs", "disabled", "num_envs", "eval_envs")]
    args += [f"env.normalize={cfg.env.normalize}"] if cfg.env.normalize else []
    return args + [f"init={cfg.checkpoint}", f"init_critic={cfg.finetune.critic}", f"seed={cfg.seed}",
                   f"device={cfg.device}", f"collector.total_frames={cfg.finetune.frames}",
                   f"logger.backend={cfg.logger.backend}", f"logger.checkpoint_interval={cfg.logger.checkpoint_interval}",
                   f"logger.dir={run_dir / 'finetune'}"]


def main(argv=None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    with refusing():  # every check, before anything is written: a command prints a refusal's one line
        cfg, resumed = load_config(argv)

        # ---------------------- the source; the fine-tuning's overrides checked before anything is written
        if resumed is None:
            cfg.checkpoint = str(Path(cfg.checkpoint).resolve())  # a resume from another folder finds it
            source = load_run(cfg.checkpoint)
            spec = source.checkpoint["agent"]
            if cfg.finetune.frames > 0 and spec.get("algorithm", "ppo") != "ppo":
                raise ValueError(f"{cfg.checkpoint} is a {spec['algorithm'].upper()} run and the fine-tuning is PPO's: "
                                 "pass finetune.frames=0 for the zero-shot evaluation alone")
            # the fine-tuning's losses are the source's (its critic learnt that value scale), unless given now
            cfg.loss = {**(source.config.get("loss") or {}), **OmegaConf.to_container(cfg.loss)}
            env_id, env_kwargs, target = centipede(cfg.env.legs, cfg.env.disabled)
            if cfg.env.normalize and cfg.env.normalize != (spec["normalize"] or "none"):
                raise ValueError(f"{cfg.checkpoint} was trained with env.normalize={spec['normalize'] or 'none'}, and its "
                                 f"weights need it; env.normalize={cfg.env.normalize} was given")
            source_robot = source.env.robot_name  # CpCentipede-8, Centipede-4+6+8, ...
            source_robots = getattr(source.env.base_env, "names", [source_robot])  # several: each robot's name
            source.env.close()
            run_dir = new_run_dir(cfg.logger.dir or
                                  f"runs/transfer_centipede/{spec['model']}-{source_robot}-to-{target}-s{cfg.seed}")
            if cfg.finetune.frames > 0:
                check_finetuning(finetune_overrides(cfg, run_dir))
            exit_if_checked(argv, cfg, f"start {run_dir}")  # --check: every check passed, nothing written

    if resumed is None:
        # -------------------------------------------------------- the zero-shot evaluation
        print(f"zero-shot: {cfg.zero_shot.episodes} deterministic episodes of {spec['model']} from {source_robot} "
              f"on {target}{' and on ' + source_robot if cfg.zero_shot.source else ''}", flush=True)
        result = {"config": OmegaConf.to_container(cfg), "source": str(cfg.checkpoint), "source_robot": source_robot,
                  "robot": target, "model": spec["model"], "normalize": spec["normalize"] or "none",
                  "zero_shot": zero_shot(source, robot_spec(spec, env_id, env_kwargs), episodes=cfg.zero_shot.episodes,
                                         max_steps=cfg.zero_shot.max_steps, seed=cfg.seed + seeds.HELD_OUT,
                                         progress=f"zero-shot on {target}")}
        if cfg.zero_shot.source:  # a source of several robots: on each of them
            sources = {source_robot: spec} if not spec.get("bodies") else {
                name: robot_spec(spec, spec["env_id"], body) for name, body in zip(source_robots, spec["bodies"])}
            evaluations = {name: zero_shot(source, own, episodes=cfg.zero_shot.episodes,
                                           max_steps=cfg.zero_shot.max_steps, seed=cfg.seed + seeds.HELD_OUT,
                                           progress=f"zero-shot on {name}")
                           for name, own in sources.items()}
            result["source_zero_shot"] = evaluations[source_robot] if not spec.get("bodies") else evaluations
        logger = make_logger(cfg.logger.backend, run_dir, video=cfg.eval.video)  # makes run_dir
        log_zero_shot(logger, result)
        if cfg.eval.video:  # the policy as it arrives on the target; the fine-tuned one's is finetune/'s
            video = zero_shot_video(source, robot_spec(spec, env_id, env_kwargs), logger,
                                    max_steps=cfg.zero_shot.max_steps, seed=cfg.seed + seeds.HELD_OUT)
            result["zero_shot_video"] = None if video is None else str(video)
        close_logger(logger)  # the fine-tuning opens its own (a W&B run of its own)
        (run_dir / "zero_shot.json").write_text(strict_json(result, indent=2))
        print(f"zero-shot on {target}: {result['zero_shot']['return_mean']:.1f} +- "
              f"{result['zero_shot']['return_std']:.1f} over {cfg.zero_shot.episodes} episodes", flush=True)
    else:
        run_dir = resumed
        result = json.loads((run_dir / "zero_shot.json").read_text())
        with refusing():  # the fine-tuning's resume, checked by its recipe before it starts
            if cfg.finetune.frames > 0 and not finetune_finished(cfg, run_dir):
                with tempfile.TemporaryDirectory() as empty:  # a fresh one: checked in an empty folder
                    check_finetuning(finetune_command(cfg, run_dir, argv) if resumes_finetuning(run_dir)
                                     else finetune_overrides(cfg, Path(empty)))
            exit_if_checked(argv, cfg, f"resume {run_dir}")

    # ------------------------------------ fine-tuning on the target: the PPO recipe with init=
    finetuned, finetune_dir = {}, run_dir / "finetune"
    if cfg.finetune.frames > 0 and not finetune_finished(cfg, run_dir):  # (stopped between its end and this summary: finished)
        if not resumes_finetuning(run_dir) and finetune_dir.exists():  # stopped before its first checkpoint: under one interval lost
            shutil.rmtree(finetune_dir)
        status = run_recipe(PPO_RECIPE, finetune_command(cfg, run_dir, argv))
        if status in STOPPED_STATUSES:
            print(f"continue the transfer with resume={run_dir} (the fine-tuning's own resume, above, would "
                  "leave this run's summary unwritten)", flush=True)
            return {"stopped": f"received {signal.Signals(status - 128).name}"}
        if status != 0:
            raise RecipeFailed(f"the fine-tuning ({PPO_RECIPE.name}) ended with exit status {status}")
    if cfg.finetune.frames > 0:
        finetuned = json.loads((finetune_dir / "summary.json").read_text())
    summary = {**{k: v for k, v in result.items() if k != "config"}, **finetuned,
               "finetune_frames": cfg.finetune.frames, "target_return": cfg.finetune.target_return,
               "frames_to_target": frames_to_reach(finetuned.get("curve", []), cfg.finetune.target_return,
                                                   start=result["zero_shot"]["return_mean"])}
    def without_returns(entry: dict) -> dict:  # each episode's return, length and end stay in zero_shot.json
        return {k: without_returns(v) if isinstance(v, dict) else v for k, v in entry.items()
                if k not in ("returns", "lengths", "terminated")}

    for key in ("zero_shot", "source_zero_shot"):
        if key in summary:
            summary[key] = without_returns(summary[key])
    (run_dir / "summary.json").write_text(strict_json(summary, indent=2))
    zero = summary["zero_shot"]
    plot_reward_curves({"zero-shot (frame 0), then fine-tuned": [(0, zero["return_mean"], zero["return_std"])] +
                        [tuple(p[:3]) for p in finetuned.get("curve", [])]}, run_dir / "reward_curve.png",
                       title=f"{summary['model']} from {summary['source_robot']} on {summary['robot']}",
                       xlabel="fine-tuning frames", ylabel="deterministic evaluation return")
    print(strict_json({k: v for k, v in summary.items() if k not in ("curve", "train_curve")}), flush=True)
    return summary


if __name__ == "__main__":
    sys.exit(run_command(main))
