"""Rusinov's transfer study end to end: size and disability transfer under three observation normalisations
(docs/results.md, "Fine-tuned against from scratch").

For each experiment (6to8: Centipede-6 to -8, 8to6, 6toCp8: to CpCentipede-8), each
normalisation (element, node_type, none) and each seed, it trains the source with
`recipes/ppo_centipede.py`, trains the target from scratch with the same recipe, and transfers
the source with `recipes/transfer_centipede.py` (zero-shot, then PPO fine-tuning). Then one
figure per experiment (as the report's Figures 3-5: fine-tuned against from scratch, per
normalisation, the zero-shot return at frame 0) and a table (study.md, study.json): zero-shot
return (and the source's own, the same episodes on its own robot) and the frames to
`target_return`, fine-tuned and from scratch.

    python recipes/transfer_study.py                                       # everything (many hours on 2 cores)
    python recipes/transfer_study.py experiments=[6to8] normalize=[element,none] seeds=[0,1]
    python recipes/transfer_study.py source_frames=200000 finetune_frames=200000 extra=[env.num_envs=16]

Every run goes into its own folder under `dir`; a run whose summary.json exists is kept, a run
stopped part way (killed, or a signal) is resumed, so running the same command again continues
the study. `extra` are overrides for every PPO run (source, from scratch and fine-tuning).
`train=false` trains nothing: the table and figures of the seeds whose runs all finished.
The fine-tuning runs start at the transfer recipe's `optim.lr` (1e-4), the source and from-scratch
runs at the PPO recipe's (3e-4); `extra=[optim.lr=X]` sets both.
"""

from __future__ import annotations

from gnnpolicy.process import set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import json
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import DictConfig

import numpy as np

from gnnpolicy.training.config import check_extra, CHECK_FLAG, exit_if_checked, refusing
from gnnpolicy.training.launch import all_finished, check_recipe, keep_or_resume
from gnnpolicy.training.study import mean_curve
from gnnpolicy.training.zero_shot import frames_to_reach
from gnnpolicy.training.scalars import strict_json
from gnnpolicy.training import parse_overrides, plot_reward_curves
from gnnpolicy.training.run import run_command

#: The recipes each run is, run as child processes.
HERE = Path(__file__).resolve().parent
PPO_RECIPE, TRANSFER_RECIPE = HERE / "ppo_centipede.py", HERE / "transfer_centipede.py"

EXPERIMENTS = {  # name: (source legs, target legs, target disabled)
    "6to8": (6, 8, False),
    "8to6": (8, 6, False),
    "6toCp8": (6, 8, True),
}
NORMALIZATIONS = ("element", "node_type", "none")


@dataclass
class Config:
    experiments: list[str] = field(default_factory=lambda: list(EXPERIMENTS))  # any of 6to8, 8to6, 6toCp8
    normalize: list[str] = field(default_factory=lambda: list(NORMALIZATIONS))  # any of element, node_type, none
    seeds: list[int] = field(default_factory=lambda: [0])  # a source, a from-scratch and a transfer run each
    model: str = "ggnn"  # the policy of every run: ggnn | mlp (moved by MLPAA)
    source_frames: int = 1_000_000  # PPO frames of each source run
    finetune_frames: int = 1_000_000  # PPO frames on the target, fine-tuned and from scratch alike
    target_return: float = 2000.0  # the return whose first evaluation counts the frames to it
    zero_shot_episodes: int = 100  # episodes of each zero-shot evaluation
    eval_interval: int = 20_000  # frames between evaluations on the target (the resolution of frames to target)
    extra: list[str] = field(default_factory=list)  # overrides for every PPO run, e.g. [env.num_envs=16]
    dir: str = "runs/transfer_study"  # where the runs, figures and table go
    train: bool = True  # false: no training; the table and figures of the seeds whose runs finished


def config(argv) -> DictConfig:
    """The study's config, every override checked (each run's by its recipe) before a run starts."""
    cfg = parse_overrides(Config, argv)
    for name, values, allowed in (("experiments", cfg.experiments, EXPERIMENTS), ("normalize", cfg.normalize, NORMALIZATIONS)):
        wrong = [v for v in values if v not in allowed]
        if wrong or not values:
            raise ValueError(f"{name}={list(values)}: allowed values are {', '.join(allowed)} (at least one)")
    if cfg.model not in ("ggnn", "mlp"):
        raise ValueError(f"model={cfg.model!r}; allowed: ggnn, mlp")
    if not cfg.seeds:
        raise ValueError("seeds=[]: give at least one seed")
    if cfg.source_frames < 1 or cfg.finetune_frames < 1:
        raise ValueError(f"source_frames={cfg.source_frames}, finetune_frames={cfg.finetune_frames}: both at least 1")
    check_extra(cfg.extra, ("model", "env.legs", "env.disabled", "env.normalize", "seed", "collector.total_frames",
                            "eval.interval", "logger.dir", "resume", "init", "checkpoint", "finetune.", "zero_shot."))
    # every override is checked now, not after hours of runs, by the PPO recipe (the transfer
    # recipe passes its share of them on to it); not when no run would start, unless --check asks
    runs = [d for name in cfg.experiments for normalize in cfg.normalize for seed in cfg.seeds
            for d in run_dirs(cfg, name, normalize, seed)]
    if CHECK_FLAG in argv or (cfg.train and not all_finished(runs)):
        with tempfile.TemporaryDirectory() as empty:
            check_recipe(PPO_RECIPE, [*ppo_args(cfg, 6, False, cfg.normalize[0], cfg.seeds[0], cfg.source_frames),
                                      f"logger.dir={empty}"])
    exit_if_checked(argv, cfg, f"run the study in {cfg.dir}")  # --check: every check passed, nothing written
    return cfg


def run_dirs(cfg, name: str, normalize: str, seed: int) -> tuple[Path, Path, Path]:
    """The folders of one experiment's source, from-scratch and transfer runs."""
    source_legs, legs, disabled = EXPERIMENTS[name]
    root, target = Path(cfg.dir), f"{'Cp' if disabled else ''}Centipede-{legs}"
    return (root / "sources" / f"{cfg.model}-Centipede-{source_legs}-{normalize}-s{seed}",
            root / "scratch" / f"{cfg.model}-{target}-{normalize}-s{seed}",
            root / "transfer" / f"{cfg.model}-{name}-{normalize}-s{seed}")


def run(cfg, script: Path, run_dir: Path, args: list[str]) -> dict | None:
    """One run, kept when finished and resumed when stopped part way (a transfer run once its
    zero-shot evaluation is written); with ``train=false`` its summary if it finished, else None."""
    if not cfg.train:
        return json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else None
    return keep_or_resume(script, run_dir, args,
                          resume_file="zero_shot.json" if script == TRANSFER_RECIPE else "checkpoint.pt")


def ppo_args(cfg, legs: int, disabled: bool, normalize: str, seed: int, frames: int) -> list[str]:
    return [f"model={cfg.model}", f"env.legs={legs}", f"env.disabled={disabled}", f"env.normalize={normalize}",
            f"seed={seed}", f"collector.total_frames={frames}", f"eval.interval={cfg.eval_interval}", *cfg.extra]


def transfer_extra(cfg) -> list[str]:
    """The ``extra`` overrides the transfer recipe shares with the PPO recipe (the networks and
    the normalisation are the source's)."""
    sections = ("env.num_envs", "env.eval_envs", "collector.", "loss.", "optim.", "eval.", "logger.")
    return [arg for arg in cfg.extra if arg.startswith(sections)]


def main(argv=None) -> dict:
    with refusing():  # every check, before the first run: a command prints a refusal's one line
        cfg = config(sys.argv[1:] if argv is None else list(argv))
    root, rows, figures = Path(cfg.dir), [], []
    for name in cfg.experiments:
        source_legs, legs, disabled = EXPERIMENTS[name]
        target = f"{'Cp' if disabled else ''}Centipede-{legs}"
        curves = {}
        for normalize in cfg.normalize:
            finetuned, scratch, seeds = [], [], []
            for seed in cfg.seeds:
                source_dir, scratch_dir, transfer_dir = run_dirs(cfg, name, normalize, seed)
                run(cfg, PPO_RECIPE, source_dir, ppo_args(cfg, source_legs, False, normalize, seed, cfg.source_frames))
                from_scratch = run(cfg, PPO_RECIPE, scratch_dir, ppo_args(cfg, legs, disabled, normalize, seed, cfg.finetune_frames))
                moved = [f"checkpoint={source_dir}", f"env.legs={legs}", f"env.disabled={disabled}", f"seed={seed}",
                         f"finetune.frames={cfg.finetune_frames}", f"finetune.target_return={cfg.target_return}",
                         f"zero_shot.episodes={cfg.zero_shot_episodes}", "zero_shot.source=true",
                         f"eval.interval={cfg.eval_interval}", *transfer_extra(cfg)]
                transferred = run(cfg, TRANSFER_RECIPE, transfer_dir, moved)
                if from_scratch is None or transferred is None:  # train=false, not finished
                    continue
                scratch.append(from_scratch)
                finetuned.append(transferred)
                seeds.append(seed)
            if not seeds:
                print(f"{name} {normalize}: no seed with finished runs, left out", flush=True)
                continue
            zero = [s["zero_shot"]["return_mean"] for s in finetuned]
            finetuned_curves = [s.get("curve", []) for s in finetuned]  # none in a copied-in zero-shot-only run
            curves[f"fine-tuned, {normalize}"] = [(0, float(np.mean(zero)), float(np.std(zero)))] + (
                mean_curve(finetuned_curves) if all(finetuned_curves) else [])
            curves[f"from scratch, {normalize}"] = mean_curve([s["curve"] for s in scratch])
            rows.append({
                "experiment": name, "normalize": normalize, "seeds": seeds, "zero_shot": zero,
                "source_own": [source_own(s) for s in finetuned],
                # both from the curves, so that a table of finished runs can be made for any target_return
                "frames_to_target_finetuned": [frames_to_reach(s.get("curve", []), cfg.target_return,
                                                               start=s["zero_shot"]["return_mean"]) for s in finetuned],
                "frames_to_target_scratch": [frames_to_reach(s["curve"], cfg.target_return) for s in scratch],
                "final_finetuned": [s.get("eval_return_mean") for s in finetuned],
                "final_scratch": [s["eval_return_mean"] for s in scratch],
            })
        if not curves:
            continue
        figure = root / f"{name}.png"
        plot_reward_curves(curves, figure, title=f"{cfg.model} {name}: fine-tuned vs from scratch on {target}",
                           xlabel="environment frames on the target")
        figures.append(str(figure))
    if not rows and not cfg.train:  # nothing finished: keep any table already there
        raise ValueError(f"train=false: no finished runs under {root} for experiments={list(cfg.experiments)}, "
                         f"normalize={list(cfg.normalize)}, seeds={list(cfg.seeds)}")
    (root / "study.json").write_text(strict_json({"target_return": cfg.target_return, "rows": rows}, indent=2))
    (root / "study.md").write_text(table(rows, cfg.target_return))
    print(table(rows, cfg.target_return), flush=True)
    return {"rows": rows, "figures": figures}


def source_own(summary: dict) -> float | None:
    """The source's return on its own robot, from a transfer run's summary (None when not evaluated:
    a run made without ``zero_shot.source=true``); of a source of several robots, the first robot's."""
    own = summary.get("source_zero_shot")
    if own is None:
        return None
    return own["return_mean"] if "return_mean" in own else next(iter(own.values()))["return_mean"]


def table(rows: list[dict], target: float) -> str:
    def cell(values):
        return ", ".join("-" if v is None else f"{v:.0f}" for v in values)

    lines = [f"| experiment | normalisation | seeds | zero-shot return | the source on its own robot | frames to {target:.0f}, fine-tuned | "
             f"frames to {target:.0f}, from scratch | final, fine-tuned | final, from scratch |",
             "|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['experiment']} | {r['normalize']} | {', '.join(map(str, r['seeds']))} | {cell(r['zero_shot'])} | {cell(r['source_own'])} | {cell(r['frames_to_target_finetuned'])} | "
              f"{cell(r['frames_to_target_scratch'])} | {cell(r['final_finetuned'])} | {cell(r['final_scratch'])} |"
              for r in rows]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(run_command(main))
