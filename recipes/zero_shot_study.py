"""Zero-shot transfer of one training command, on every seed: does its policy walk on other Centipedes?

For each seed it trains a source with `recipes/ppo_centipede.py` and the overrides in `source`
(none: the main job), then moves it with `recipes/transfer_centipede.py ... finetune.frames=0`
to each target (NerveNet's five from Centipede-6 by default: Centipede-8, -10, -12, CpCentipede-8
and -10; `episodes` deterministic episodes each) and to its own robot (`zero_shot.source=true`
with the first target). Then a table (study.md, study.json) of each seed's return and falls on
each robot, the mean share of the source's own return and the seeds at or above NerveNet's
published return, and a figure of the same (zero_shot.png). The own robot of a source trained on
several bodies is its Centipede-6 where it has one, else its first. Measured: docs/results.md,
"Zero-shot from Centipede-6", and the candidates tried in docs/transfer.md (a list inside `source`
is quoted: `'source=["env.legs=[4,6]"]'`).

    python recipes/zero_shot_study.py                                             # the main job, seeds 0-4
    python recipes/zero_shot_study.py name=mix46 'source=["env.legs=[4,6]",collector.total_frames=2000000]'
    python recipes/zero_shot_study.py seeds=[0,1,2] targets=[8,Cp8] train=false   # the table of finished runs

Every run goes into its own folder under `dir`/`name` (`source-s<seed>`, `to-<target>-s<seed>`);
a finished run is kept and a stopped one resumed, so the same command continues the study, and a
source trained by the PPO recipe with the same overrides can be copied in as `source-s<seed>`.
"""

from __future__ import annotations

from gnnpolicy.process import set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import json
import re
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import DictConfig

from gnnpolicy.training import parse_overrides
from gnnpolicy.training.config import CHECK_FLAG, exit_if_checked, refusing
from gnnpolicy.training.launch import all_finished, check_recipe, keep_or_resume
from gnnpolicy.training.run import run_command
from gnnpolicy.training.scalars import strict_json
from gnnpolicy.training.study import plot_zero_shot, zero_shot_rows, zero_shot_table

#: The recipes each run is, run as child processes.
HERE = Path(__file__).resolve().parent
PPO_RECIPE, TRANSFER_RECIPE = HERE / "ppo_centipede.py", HERE / "transfer_centipede.py"
TARGET = re.compile(r"^(Cp)?(\d+)$")  # 8: Centipede-8; Cp8: CpCentipede-8


@dataclass
class Config:
    source: list[str] = field(default_factory=list)  # ppo_centipede.py overrides of the source runs; []: the main job
    name: str = "main"  # the command's label: its runs go under dir/name
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2, 3, 4])  # a source and its zero-shot runs each
    targets: list[str] = field(default_factory=lambda: ["8", "10", "12", "Cp8", "Cp10"])  # N: Centipede-N; CpN: CpCentipede-N
    episodes: int = 100  # deterministic episodes of each zero-shot evaluation
    max_steps: int = 1000  # steps of each episode at most (the Centipedes' time limit)
    dir: str = "runs/zero_shot_study"  # where the runs, the table and the figure go
    train: bool = True  # false: no training; the table and figure of the seeds whose runs finished


def config(argv) -> DictConfig:
    """The study's config, every override checked (the sources' by the PPO recipe) before a run starts."""
    cfg = parse_overrides(Config, argv)
    wrong = [t for t in cfg.targets if not TARGET.match(str(t)) or int(TARGET.match(str(t)).group(2)) < 4]
    if wrong or not cfg.targets:
        raise ValueError(f"targets={list(cfg.targets)}: each is N (Centipede-N) or CpN (CpCentipede-N) with N >= 4, "
                         "at least one")
    if not cfg.seeds:
        raise ValueError("seeds=[]: give at least one seed")
    if cfg.episodes < 1 or cfg.max_steps < 1:
        raise ValueError(f"episodes={cfg.episodes}, max_steps={cfg.max_steps}: both must be at least 1")
    if not re.match(r"^[\w.+-]+$", cfg.name):
        raise ValueError(f"name={cfg.name!r}: letters, digits and . _ + - only (it names a folder)")
    if any(arg.split("=", 1)[0] in ("seed", "logger.dir", "resume") for arg in cfg.source):
        raise ValueError(f"source={list(cfg.source)}: seed, logger.dir and resume are the study's to set")
    runs = [d for seed in cfg.seeds for d in (source_dir(cfg, seed), *(target_dir(cfg, t, seed) for t in cfg.targets))]
    if CHECK_FLAG in argv or (cfg.train and not all_finished(runs)):  # the sources' overrides, by the PPO recipe, before hours of runs
        with tempfile.TemporaryDirectory() as empty:
            check_recipe(PPO_RECIPE, [*cfg.source, f"seed={cfg.seeds[0]}", f"logger.dir={empty}/run"])
    exit_if_checked(argv, cfg, f"run the study in {Path(cfg.dir) / cfg.name}")
    return cfg


def source_dir(cfg, seed: int) -> Path:
    return Path(cfg.dir) / cfg.name / f"source-s{seed}"


def target_dir(cfg, target: str, seed: int) -> Path:
    """The folder of a source's zero-shot run on ``target``."""
    return Path(cfg.dir) / cfg.name / f"to-{target}-s{seed}"


def robot(target: str) -> tuple[str, int, bool]:
    """A target's robot name, legs and whether its back legs are disabled."""
    disabled, legs = TARGET.match(str(target)).groups()
    return f"{'Cp' if disabled else ''}Centipede-{legs}", int(legs), bool(disabled)


def run(cfg, script: Path, run_dir: Path, args: list[str]) -> dict | None:
    """One run, kept when finished and resumed when stopped part way; with ``train=false`` its
    summary if it finished, else None."""
    if not cfg.train:
        return json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else None
    return keep_or_resume(script, run_dir, args,
                          resume_file="zero_shot.json" if script == TRANSFER_RECIPE else "checkpoint.pt")


def own_robot(source_zero_shot: dict) -> dict:
    """The source's evaluation on its own robot: of a source of several robots, its Centipede-6's, else its first's."""
    if "return_mean" in source_zero_shot:
        return source_zero_shot
    return source_zero_shot.get("Centipede-6") or next(iter(source_zero_shot.values()))


def main(argv=None) -> dict:
    with refusing():  # every check, before the first run: a command prints a refusal's one line
        cfg = config(sys.argv[1:] if argv is None else list(argv))
    root = Path(cfg.dir) / cfg.name
    own, moved = {}, {robot(t)[0]: {} for t in cfg.targets}
    for seed in cfg.seeds:
        source = source_dir(cfg, seed)
        if run(cfg, PPO_RECIPE, source, [*cfg.source, f"seed={seed}"]) is None:
            continue  # train=false: not finished
        for index, target in enumerate(cfg.targets):
            name, legs, disabled = robot(target)
            summary = run(cfg, TRANSFER_RECIPE, target_dir(cfg, target, seed), [
                f"checkpoint={source}", f"env.legs={legs}", f"env.disabled={str(disabled).lower()}", "finetune.frames=0",
                f"zero_shot.episodes={cfg.episodes}", f"zero_shot.max_steps={cfg.max_steps}",
                f"zero_shot.source={str(index == 0).lower()}", f"seed={seed}"])
            if summary is None:
                continue
            moved[name][seed] = summary["zero_shot"]
            if "source_zero_shot" in summary:
                own[seed] = own_robot(summary["source_zero_shot"])
    moved = {name: {s: v for s, v in runs.items() if s in own} for name, runs in moved.items()}
    if not own:
        raise ValueError(f"no seed has its source and its first target's zero-shot run finished under {root}")
    rows = zero_shot_rows(own, moved)
    root.mkdir(parents=True, exist_ok=True)
    (root / "study.json").write_text(strict_json({"source": list(cfg.source), "episodes": cfg.episodes, "rows": rows}, indent=2))
    table = zero_shot_table(rows)
    (root / "study.md").write_text(f"`python recipes/ppo_centipede.py {' '.join(cfg.source)}`, zero-shot:\n\n{table}")
    plot_zero_shot(rows, root / "zero_shot.png", title=f"{cfg.name}: zero-shot from its own robot")
    print(table, flush=True)
    return {"rows": rows, "figure": str(root / "zero_shot.png")}


if __name__ == "__main__":
    sys.exit(run_command(main))
