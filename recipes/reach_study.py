"""Oliva et al.'s Table I end to end: five models on the two reaching tasks, several seeds each
(docs/results.md, "Table I: reaching with camera images").

Trains every (task, model, seed) with `recipes/ppo_reach.py`, then writes one figure per task
(the mean evaluation curve over seeds per model with the spread between seeds, like the paper's
Figures 4 and 5) and the table (table.md, table.json) beside the paper's numbers: per model the
mean over seeds of each run's mean evaluation return over its last 100k frames and of the
episodes' standard deviation there (the paper's measure; `gnnpolicy.training.study.last_frames_mean`),
the spread between the seeds' means, the final return, the success rate and the training
frames per second.

    python recipes/reach_study.py                                      # everything: 5 models x 2 tasks x 3 seeds, 1M frames
    python recipes/reach_study.py tasks=[planar] seeds=[0,1,2]
    python recipes/reach_study.py tasks=[arm] models=[cnn-gn,gn,cnn-mlp-img] seeds=[0] frames=500000
    python recipes/reach_study.py extra=[env.threads=1]

Every run goes into `dir/<task>/<model>-s<seed>`; a finished run is kept and a stopped one
resumed, so running the same command again continues the study. `extra` are overrides for
every run. `train=false` trains nothing: the table and figures of the runs that finished.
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
from gnnpolicy.training.study import last_frames_mean, mean_curve
from gnnpolicy.training.reach_config import TASKS
from gnnpolicy.training.scalars import strict_json
from gnnpolicy.training import parse_overrides, plot_reward_curves
from gnnpolicy.training.run import run_command

#: The recipe each run is, run as a child process.
REACH_RECIPE = Path(__file__).resolve().with_name("ppo_reach.py")

#: Table I of Oliva et al.: mean (std) over 5 runs of 1M steps, over the last 100k steps.
PAPER = {
    "planar": {"cnn-gn": (250, 22.7), "cnn-mlp": (251, 21.1), "cnn-mlp-img": (175, 42.1), "gn": (262, 13.4),
               "mlp": (272, 9.3)},
    "arm": {"cnn-gn": (-94, 22.9), "cnn-mlp": (-102, 26.3), "cnn-mlp-img": (-408, 52.2), "gn": (-61, 15.9),
            "mlp": (-63, 14.3)},
}
TASK_NAMES = {"planar": "2-DoF planar arm", "arm": "6-DoF arm"}


@dataclass
class Config:
    tasks: list[str] = field(default_factory=lambda: ["planar", "arm"])  # any of planar, arm
    models: list[str] = field(default_factory=lambda: ["cnn-gn", "cnn-mlp", "cnn-mlp-img", "gn", "mlp"])  # any of the five
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])  # one run per task, model and seed
    frames: int = 1_000_000  # frames of every run (the paper: 1M)
    last_frames: int = 100_000  # the table's return: the mean of each run's evaluations over its last this many frames
    extra: list[str] = field(default_factory=list)  # overrides for every run, e.g. [env.threads=1]
    train: bool = True  # false: no training; the table and figures of the runs that finished, the others left out
    dir: str = "runs/reach_study"  # where the runs, figures and table go


def config(argv) -> DictConfig:
    """The study's config, every override checked (each run's by its recipe) before a run starts."""
    cfg = parse_overrides(Config, argv)
    for name, values, allowed in (("tasks", cfg.tasks, TASKS), ("models", cfg.models, PAPER["planar"])):
        wrong = [v for v in values if v not in allowed]
        if wrong or not values:
            raise ValueError(f"{name}={list(values)}: allowed values are {', '.join(allowed)} (at least one)")
    if not cfg.seeds:
        raise ValueError("seeds=[]: give at least one seed")
    if cfg.frames < 1 or cfg.last_frames < 1:
        raise ValueError(f"frames={cfg.frames}, last_frames={cfg.last_frames}: both at least 1")
    check_extra(cfg.extra, ("model", "env.task", "seed", "collector.total_frames", "logger.dir", "resume"))
    runs = [run_dir(cfg, task, model, seed) for task in cfg.tasks for model in cfg.models for seed in cfg.seeds]
    if CHECK_FLAG in argv or (cfg.train and not all_finished(runs)):  # every override checked now, by the recipe, not after hours of runs
        with tempfile.TemporaryDirectory() as empty:
            check_recipe(REACH_RECIPE, [f"model={cfg.models[0]}", f"env.task={cfg.tasks[0]}",
                                        f"collector.total_frames={cfg.frames}", *cfg.extra, f"logger.dir={empty}"])
    exit_if_checked(argv, cfg, f"run the study in {cfg.dir}")  # --check: every check passed, nothing written
    return cfg


def run_dir(cfg, task: str, model: str, seed: int) -> Path:
    return Path(cfg.dir) / task / f"{model}-s{seed}"


def main(argv=None) -> dict:
    with refusing():  # every check, before the first run: a command prints a refusal's one line
        cfg = config(sys.argv[1:] if argv is None else list(argv))
    root, rows, figures = Path(cfg.dir), [], []
    for task in cfg.tasks:
        curves = {}
        for model in cfg.models:
            summaries, seeds = [], []
            for seed in cfg.seeds:
                folder = run_dir(cfg, task, model, seed)
                if cfg.train:
                    summaries.append(keep_or_resume(REACH_RECIPE, folder, [
                        f"model={model}", f"env.task={task}", f"seed={seed}", f"collector.total_frames={cfg.frames}",
                        *cfg.extra]))
                elif (folder / "summary.json").exists():
                    summaries.append(json.loads((folder / "summary.json").read_text()))
                else:
                    continue
                seeds.append(seed)
            if not summaries:
                print(f"{task} {model}: no finished run, left out", flush=True)
                continue
            last = [last_frames_mean(s["curve"], cfg.last_frames) for s in summaries]
            curves[model] = mean_curve([s["curve"] for s in summaries])
            rows.append({
                "task": task, "model": model, "seeds": seeds, "frames": [s["frames"] for s in summaries],
                "last_mean": float(np.mean([m for m, _ in last])), "last_std": float(np.mean([sd for _, sd in last])),
                "between_seeds_std": float(np.std([m for m, _ in last])),
                "final": [s["eval_return_mean"] for s in summaries],
                "success_rate": [s["success_rate"] for s in summaries], "fps": [s["fps"] for s in summaries],
                "encoder_rmse_m": [s["held_out"].get("encoder_rmse_m") for s in summaries],
                "mean_predictor_rmse_m": [s["held_out"].get("mean_predictor_rmse_m") for s in summaries],
                "paper": PAPER[task][model],
            })
        figure = root / f"{task}.png"
        plot_reward_curves({f"{model} ({len(rows_of(rows, task, model)['seeds'])} seeds)": curve
                            for model, curve in curves.items()}, figure,
                           title=f"PPO on the {TASK_NAMES[task]}: evaluation, mean over seeds")
        figures.append(str(figure))
    (root / "table.json").write_text(strict_json({"last_frames": cfg.last_frames, "rows": rows}, indent=2))
    (root / "table.md").write_text(table(rows, cfg.last_frames))
    print(table(rows, cfg.last_frames), flush=True)
    return {"rows": rows, "figures": figures}


def rows_of(rows: list[dict], task: str, model: str) -> dict:
    return next(r for r in rows if r["task"] == task and r["model"] == model)


def table(rows: list[dict], last_frames: int) -> str:
    def cells(values, fmt):
        return ", ".join("-" if v is None else format(v, fmt) for v in values)

    lines = [f"| task | model | seeds | frames | return, last {last_frames // 1000}k frames (episodes' std; std between seeds) | "
             "paper (1M, 5 runs) | final return | success rate | encoder / mean-predictor error (m) | frames/s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        errors = "-" if r["encoder_rmse_m"][0] is None else (
            f"{cells(r['encoder_rmse_m'], '.3f')} / {cells(r['mean_predictor_rmse_m'], '.3f')}")
        lines.append(
            f"| {r['task']} | {r['model']} | {len(r['seeds'])} | {cells(r['frames'], 'd')} | "
            f"{r['last_mean']:.1f} ({r['last_std']:.1f}; {r['between_seeds_std']:.1f}) | "
            f"{r['paper'][0]} +- {r['paper'][1]} | {cells(r['final'], '.1f')} | {cells(r['success_rate'], '.2f')} | "
            f"{errors} | {cells(r['fps'], '.0f')} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(run_command(main))
