"""Rebuild every table and figure of docs/results.md (and the README's results at a glance) from
the run data in results/data/ and the benchmark outputs in results/benchmarks/.

    python results/build.py            # the tables into the pages, the figures into docs/figures/
    python results/build.py --check    # fail if a table of a page is not what the data give

Each table stands in its page between ``<!-- table: NAME -->`` and ``<!-- end -->``; the
text around the tables is written by hand. A run's file is the ``summary.json`` (or
``zero_shot.json``) its recipe wrote, without the per-step training curve; the published numbers
are the papers' (NerveNet: Wang et al. 2018, Figure 4a and Table 1; Oliva et al., Table I).
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "results" / "data"
BENCHMARKS = ROOT / "results" / "benchmarks"
PAGES = [ROOT / "docs" / "results.md", ROOT / "README.md", ROOT / "docs" / "transfer.md"]
FIGURES = ROOT / "docs" / "figures"

#: NerveNet's published zero-shot returns from Centipede-6 (GGNN; MLPAA), its Figure 4a.
NERVENET_ZERO_SHOT = {"Centipede-8": (1674.9, 21.1), "Centipede-10": (940.5, -42.4), "Centipede-12": (367.7, -14.4),
                      "CpCentipede-8": (523.6, 36.5), "CpCentipede-10": (504.0, 12.8)}
TARGETS = [("Centipede-8", "8-false"), ("Centipede-10", "10-false"), ("Centipede-12", "12-false"),
           ("CpCentipede-8", "8-true"), ("CpCentipede-10", "10-true")]


def load(path: str) -> dict:
    return json.loads((DATA / path).read_text())


def mean_std(values: list[float]) -> str:
    return f"{statistics.fmean(values):.1f} +- {statistics.pstdev(values):.1f}" if len(values) > 1 else f"{values[0]:.1f}"


def markdown(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------- PPO
def ppo_table() -> str:
    rows = []
    for model in ("ggnn", "mlp"):
        finals = [load(f"ppo_centipede6/{model}-s{s}.json")["eval_return_mean"] for s in range(5)]
        rows.append([f"{model.upper()} (this project)", "0-4", ", ".join(f"{v:.1f}" for v in finals),
                     f"**{statistics.median(finals):.1f}**", mean_std(finals), "1.0M"])
    current = [load(f"ppo_centipede6_current/ggnn-s{s}.json") for s in (0, 1)]
    rows.append(["GGNN, the current recipe (one run alone)", "0, 1", ", ".join(f"{r['eval_return_mean']:.1f}" for r in current),
                 "", mean_std([r["eval_return_mean"] for r in current]), "1.0M"])
    rows.append(["NerveNet GGNN (published)", "", "", "", "2507.1 +- 738.4", "about 5.8M"])
    rows.append(["NerveNet MLP (published)", "", "", "", "2793.0 +- 1005.2", "about 2M"])
    return markdown(["policy", "seeds", "final return per seed (20 episodes)", "median", "mean +- std over seeds",
                     "frames"], rows)


def precision_table() -> str:
    """The main job in bf16 mixed precision beside its float32 seeds: learning, not speed."""
    def at(curve: list, frames: int) -> str:
        return f"{min(curve, key=lambda point: abs(point[0] - frames))[1]:.0f}"

    groups = [("float32 (`optim.precision=fp32`, the default), an earlier build", "ppo_centipede6", range(5)),
              ("float32, the current recipe", "ppo_centipede6_current", (0, 1)),
              ("bf16 mixed (`optim.precision=bf16`)", "ppo_centipede6_bf16", (0, 1))]
    rows = []
    for name, folder, seeds in groups:
        runs = [(seed, load(f"{folder}/ggnn-s{seed}.json")) for seed in seeds if (DATA / folder / f"ggnn-s{seed}.json").exists()]
        finals = [run["eval_return_mean"] for _, run in runs]
        rows.append([name, ", ".join(str(seed) for seed, _ in runs), ", ".join(f"{v:.1f}" for v in finals), mean_std(finals),
                     ", ".join(at(run["curve"], 500_000) for _, run in runs),
                     ", ".join(at(run["curve"], 700_000) for _, run in runs)])
    return markdown(["GGNN main job, 1M frames", "seeds", "final return per seed (20 episodes)", "mean +- std",
                     "evaluation at 500k frames", "at 700k"], rows)


# ---------------------------------------------------------------------------------- TD3
def lowest_after(curve: list, level: float) -> float | None:
    """The lowest evaluation after the first that reached ``level`` (None if none did)."""
    reached = next((i for i, point in enumerate(curve) if point[1] >= level), None)
    return None if reached is None else min(point[1] for point in curve[reached + 1:] or curve[reached:])


def td3_table() -> str:
    rows = []
    for name, label in (("ggnn", "GGNN actor and Q networks"), ("mlp-b100", "MLP 256-256")):
        runs = [load(f"td3/{name}-s{s}.json") for s in (0, 1, 2) if (DATA / f"td3/{name}-s{s}.json").exists()]
        finals = [r["eval_return_mean"] for r in runs]
        lows = [lowest_after(r["curve"][:-1], 750) for r in runs]
        rows.append([label, ", ".join(str(r["seed"]) for r in runs), ", ".join(f"{v:.1f}" for v in finals),
                     mean_std(finals), ", ".join("-" if v is None else f"{v:.0f}" for v in lows),
                     f"{runs[0]['frames'] / 1000:.0f}k"])
    return markdown(["actor and critics", "seeds", "final return per seed (20 episodes)", "mean +- std",
                     "lowest evaluation after first reaching 750", "frames"], rows)


def td3_ablation_table() -> str:
    def at(curve, frames):
        return min(curve, key=lambda point: abs(point[0] - frames))[1]

    rows = []
    default = [at(load(f"td3/ggnn-s{s}.json")["curve"][:-1], 150_528) for s in (0, 1, 2)]
    rows.append(["tanh x bound, tanh hidden units (the default)*", *(f"{v:.1f}" for v in default), mean_std(default),
                 "needed for off-policy training"])
    claims = {"relu": "ReLU \"broke the training\": **not reproduced**",
              "linear": "a linear output not feasible: **not reproduced**"}
    for variant, label in (("relu", "ReLU hidden units"), ("linear", "linear output, clipped by the env")):
        finals = []
        for s in (0, 1, 2):
            name = f"td3/ggnn-{variant}-s{s}-ext.json" if (DATA / f"td3/ggnn-{variant}-s{s}-ext.json").exists() \
                else f"td3/ggnn-{variant}-s{s}.json"
            finals.append(load(name)["eval_return_mean"])
        rows.append([label, *(f"{v:.1f}" for v in finals), mean_std(finals), claims[variant]])
    return markdown(["variant, 150k frames", "seed 0", "seed 1", "seed 2", "mean +- std", "Rusinov's report"], rows)


# ---------------------------------------------------------------------------------- transfer
def zero_shot_file(kind: str, seed: int, target: str) -> dict | None:
    """The zero-shot result of source ``kind`` (element, none, mlp) seed ``seed`` on ``target`` (``"8-false"``)."""
    candidates = {
        "element": [f"transfer/zero_shot/ggnn-s{seed}-to-{target}.json"],
        "mlp": [f"transfer/zero_shot/mlp-s{seed}-to-{target}.json"],
        "none": [f"transfer/study/zero_shot/ggnn-none-s{seed}-to-{target}.json"]
        + ([{"8-false": "transfer/study/transfer/ggnn-6to8-none-s0.zero_shot.json",
             "8-true": "transfer/study/transfer/ggnn-6toCp8-none-s0.zero_shot.json"}.get(target, "")] if seed == 0 else []),
    }[kind]
    return next((load(c) for c in candidates if c and (DATA / c).exists()), None)


def cell(results: list[dict | None], key: str = "zero_shot", published: float | None = None) -> str:
    found = [r[key] for r in results if r is not None and r.get(key)]
    if not found:
        return "not run"
    means = [f["return_mean"] for f in found]
    falls = [f.get("terminated_episodes") for f in found]
    spread = f" ({min(means):.0f} to {max(means):.0f})" if len(means) > 1 else ""
    fell = f"; falls {', '.join(str(f) for f in falls)}" if all(f is not None for f in falls) else ""
    below = published is not None and statistics.fmean(means) < published
    return f"{statistics.fmean(means):.1f}{spread}{fell}" + (": **below NerveNet**" if below else "")


def transfer_table() -> str:
    rows = []
    for kind, label in (("element", "GGNN, per-element statistics (the main job)"), ("none", "GGNN, env.normalize=none"),
                        ("mlp", "MLP moved by MLPAA")):
        per_target = {name: [zero_shot_file(kind, s, key) for s in (0, 1, 2)] for name, key in TARGETS}
        own = [next((r for r in (per_target[name][s] for name, _ in TARGETS) if r and r.get("source_zero_shot")), None)
               for s in (0, 1, 2)]  # each seed's source on its own robot, in seed order
        seeds = sum(1 for r in per_target["Centipede-8"] if r is not None)
        rows.append([label, seeds, cell(own, "source_zero_shot"),
                     *(cell(per_target[name], published=NERVENET_ZERO_SHOT[name][0] if kind != "mlp" else None)
                       for name, _ in TARGETS)])
    rows.append(["NerveNet GGNN (published)", "", "", *(f"{NERVENET_ZERO_SHOT[n][0]}" for n, _ in TARGETS)])
    rows.append(["NerveNet MLPAA (published)", "", "", *(f"{NERVENET_ZERO_SHOT[n][1]}" for n, _ in TARGETS)])
    return markdown(["source: Centipede-6, 1M frames", "seeds", "Centipede-6 (own)", *(n for n, _ in TARGETS)], rows)


def mixed_table() -> str:
    """One policy on Centipede-4, -6 and -8 at once against Centipede-8 alone with the same networks."""
    mix = {t: load(f"transfer/mixed/mix468-s0-to-{t}.json") for t in ("10-false", "12-false", "10-true")}
    own = mix["10-false"]["source_zero_shot"]
    control = {t: load(f"transfer/mixed/control8-s0-to-{t}.json") for t in ("10-false", "12-false", "10-true")}
    return markdown(
        ["policy (seed 0, 1M frames in all)", "Centipede-4", "Centipede-6", "Centipede-8", "Centipede-10", "Centipede-12",
         "CpCentipede-10"],
        [["one GGNN on 4, 6 and 8 legs", *(f"{own[f'Centipede-{n}']['return_mean']:.1f} (own)" for n in (4, 6, 8)),
          *(f"{mix[t]['zero_shot']['return_mean']:.1f}" for t in ("10-false", "12-false", "10-true"))],
         ["Centipede-8 alone, same networks", "", "", f"{control['10-false']['source_zero_shot']['return_mean']:.1f} (own)",
          *(f"{control[t]['zero_shot']['return_mean']:.1f}" for t in ("10-false", "12-false", "10-true"))],
         ["NerveNet GGNN from Centipede-6 (published)", "", "", "", "940.5", "367.7", "504.0"]])


def study_table() -> str:
    """The normalisation study: zero-shot, then fine-tuned against from scratch on the target."""
    study = load("transfer/study/study.json")
    target = study["target_return"]

    def frames(values):
        return ", ".join("never" if v is None else f"{v / 1000:.0f}k" for v in values)

    rows = [[r["experiment"], r["normalize"], f"{r['zero_shot'][0]:.1f}", frames(r["frames_to_target_finetuned"]),
             frames(r["frames_to_target_scratch"]), f"{r['final_finetuned'][0]:.1f}", f"{r['final_scratch'][0]:.1f}"]
            for r in study["rows"]]
    return markdown(["pair", "statistics", "zero-shot (100 episodes)", f"frames to {target:.0f}, fine-tuned",
                     f"frames to {target:.0f}, from scratch", "final, fine-tuned", "final, from scratch"], rows)


def candidates_table() -> str:
    """What was tried for a transfer that holds on every seed: each seed's zero-shot return (falls
    of 100 episodes, where recorded) on its own Centipede-6 and on NerveNet's five targets."""
    def one(result, key="zero_shot"):
        if result is None or not result.get(key):
            return "-"
        entry = result[key]
        entry = entry.get("Centipede-6", entry) if "return_mean" not in entry else entry
        falls = entry.get("terminated_episodes")
        return f"{entry['return_mean']:.0f}" + ("" if falls is None else f" ({falls})")

    def candidate(path):  # the zero-shot files of one candidate, by seed and target
        return lambda seed, target: (load(path.format(seed=seed, target=target))
                                     if (DATA / path.format(seed=seed, target=target)).exists() else None)

    rows = []
    for label, get, own in (
        ("Centipede-6, per-element statistics (the main job)", lambda s, t: zero_shot_file("element", s, t), "source"),
        ("Centipede-6, `env.normalize=none`", lambda s, t: zero_shot_file("none", s, t), "source"),
        ("Centipede-6 and CpCentipede-6 at once, `env.normalize=none`",
         candidate("transfer/candidates/mix6cp6-none-s{seed}-to-{target}.json"), "6-false"),
        ("Centipede-4 and Centipede-6 at once (the mixed defaults; 2M frames)",
         candidate("transfer/candidates/mix4c6-s{seed}-to-{target}.json"), "source"),
    ):
        cells = []
        for target in ("own", *(key for _, key in TARGETS)):
            per_seed = []
            for seed in (0, 1, 2):
                if target != "own":
                    per_seed.append(one(get(seed, target)))
                elif own == "source":
                    source = next((r for r in (get(seed, t) for _, t in TARGETS) if r and r.get("source_zero_shot")), None)
                    per_seed.append(one(source, "source_zero_shot"))
                else:
                    per_seed.append(one(get(seed, own)))
            cells.append(" / ".join(per_seed))
        rows.append([label, *cells])
    rows.append(["NerveNet GGNN (published)", "", *(f"{NERVENET_ZERO_SHOT[n][0]}" for n, _ in TARGETS)])
    return markdown(["trained on (1M frames), seeds 0 / 1 / 2", "Centipede-6 (own)", *(n for n, _ in TARGETS)], rows)


# ---------------------------------------------------------------------------------- Table I
def table_one() -> str:
    table = load("reach/table.json")
    rows = []
    for r in table["rows"]:
        success = r["success_rate"]
        rows.append([r["task"], r["model"], len(r["seeds"]), f"{r['frames'][0] / 1000:.0f}k",
                     f"{r['last_mean']:.1f} +- {r['last_std']:.1f} [{r['between_seeds_std']:.1f}]",
                     f"{r['paper'][0]} +- {r['paper'][1]}",
                     f"{min(success):.0%} to {max(success):.0%}" if len(success) > 1 else f"{success[0]:.0%}"])
    return markdown(["arm", "model", "seeds", "frames", "return, last 100k frames (episodes' std) [std between seeds]",
                     "paper (1M frames, 5 runs)", "success, final policy"], rows)


def glance_table() -> str:
    """The README's results at a glance, from the same data as the tables of docs/results.md."""
    ppo = {m: [load(f"ppo_centipede6/{m}-s{s}.json")["eval_return_mean"] for s in range(5)] for m in ("ggnn", "mlp")}

    def zero_shot(kind, target):
        means = [r["zero_shot"]["return_mean"] for r in (zero_shot_file(kind, s, target) for s in (0, 1, 2)) if r]
        return statistics.fmean(means), min(means), max(means)

    c8, cp8, cp8_none = zero_shot("element", "8-false"), zero_shot("element", "8-true"), zero_shot("none", "8-true")
    td3 = [load(f"td3/ggnn-s{s}.json")["eval_return_mean"] for s in (0, 1, 2)]
    planar = next(r for r in load("reach/table.json")["rows"] if r["task"] == "planar" and r["model"] == "cnn-gn")
    rows = [
        ["PPO, GGNN on Centipede-6, 1M frames, 5 seeds: median (lowest to highest seed)",
         f"{statistics.median(ppo['ggnn']):.1f} ({min(ppo['ggnn']):.1f} to {max(ppo['ggnn']):.1f})",
         "NerveNet 2507.1 +- 738.4 (5.8M frames)"],
        ["PPO, MLP on Centipede-6, 1M frames, 5 seeds: median", f"{statistics.median(ppo['mlp']):.1f}",
         "NerveNet 2793.0 +- 1005.2"],
        ["zero-shot Centipede-6 to -8, 100 episodes: mean of 3 sources (lowest to highest)",
         f"{c8[0]:.1f} ({c8[1]:.0f} to {c8[2]:.0f})",
         f"NerveNet {NERVENET_ZERO_SHOT['Centipede-8'][0]}"],
        ["zero-shot Centipede-6 to CpCentipede-8",
         f"{cp8[0]:.1f} (not reproduced; {cp8_none[0]:.1f} without normalisation)",
         f"NerveNet {NERVENET_ZERO_SHOT['CpCentipede-8'][0]}"],
        ["TD3, GGNN on Centipede-6, 200k frames (batch 100, 0.25 updates a frame), 3 seeds: mean +- std",
         f"{mean_std(td3)}, each seed falls once and recovers",
         "\"stable high rewards\""],
        [f"Table I, CNN-GN on the 2-DoF arm, {len(planar['seeds'])} seeds, {planar['frames'][0] // 1000}k frames: "
         "mean of the last 100k frames' evaluations",
         f"{planar['last_mean']:.1f}", f"{planar['paper'][0]} +- {planar['paper'][1]} (1M frames)"],
    ]
    return markdown(["experiment", "this project", "published"], rows)


# ---------------------------------------------------------------------------------- speed
def benchmark_table(name: str, index: int = 0) -> str:
    """The ``index``-th markdown table of a benchmark's saved output, with its command, CPU and date."""
    text = (BENCHMARKS / f"{name}.txt").read_text()
    meta = dict(re.findall(r"^# (command|date|cpu): (.*)$", text, flags=re.M))
    tables = re.findall(r"((?:^\|.*\|\n)+)", text, flags=re.M)
    return (f"`{meta['command']}` ({meta['cpu']}; {meta['date']}):\n\n" + tables[index].strip())


TABLES = {
    "ppo": ppo_table, "td3": td3_table, "td3_ablation": td3_ablation_table, "transfer": transfer_table,
    "precision": precision_table, "mixed": mixed_table, "study": study_table, "table_one": table_one, "glance": glance_table, "candidates": candidates_table,
    "speed_train": lambda: benchmark_table("train_speed"), "speed_ppo_bf16": lambda: benchmark_table("ppo_bf16_speed"), "speed_td3": lambda: benchmark_table("td3_speed"),
    "speed_update": lambda: benchmark_table("update_rate"), "speed_env": lambda: benchmark_table("env_speed"),
    "speed_layers": lambda: benchmark_table("gnn_layers-2026-12-13"), "speed_reach": lambda: benchmark_table("reach_speed"),
}


# ---------------------------------------------------------------------------------- figures
def figures() -> list[Path]:
    from matplotlib.figure import Figure

    FIGURES.mkdir(exist_ok=True)
    written = []

    def curves(ax, runs, label):
        import numpy as np

        frames = sorted(set.intersection(*({p[0] for p in r["curve"]} for r in runs)))  # the final evaluation too
        values = np.array([[dict((p[0], p[1]) for p in r["curve"])[f] for f in frames] for r in runs])
        ax.plot(np.array(frames) / 1e6, values.mean(0), label=label if len(runs) == 1 else f"{label} ({len(runs)} seeds)")
        ax.fill_between(np.array(frames) / 1e6, values.min(0), values.max(0), alpha=0.2)

    def study(pair: str, target: str):
        def with_zero_shot(norm):  # the fine-tuning's curve from its zero-shot return at frame 0
            run = load(f"transfer/study/transfer/ggnn-{pair}-{norm}-s0.json")
            zero = run["zero_shot"]
            return {**run, "curve": [[0, zero["return_mean"], zero["return_std"]], *run["curve"]]}

        return [([with_zero_shot(norm)], f"fine-tuned, {norm} statistics") for norm in ("element", "none")] + [
            ([load(f"transfer/study/scratch/ggnn-{target}-{norm}-s0.json")], f"from scratch, {norm} statistics")
            for norm in ("element", "none")]

    planar = {}
    for path in sorted((DATA / "reach" / "planar").glob("*.json")):
        planar.setdefault(path.stem.rsplit("-s", 1)[0], []).append(json.loads(path.read_text()))
    for name, title, groups, published in (
        ("ppo_centipede6.png", "PPO on Centipede-6: evaluation return (mean, lowest to highest seed)",
         [([load(f"ppo_centipede6/{m}-s{s}.json") for s in range(5)], m.upper()) for m in ("ggnn", "mlp")],
         [(2507.1, "NerveNet GGNN (5.8M frames)")]),
        ("td3_centipede6.png", "TD3 on Centipede-6 (GGNN actor and Q networks)",
         [([load(f"td3/ggnn-s{s}.json") for s in (0, 1, 2)], "GGNN")], []),
        ("transfer_6toCp8.png", "Centipede-6 to CpCentipede-8: fine-tuned against from scratch (seed 0)",
         study("6toCp8", "CpCentipede-8"), []),
        ("reach_planar.png", "PPO on the 2-DoF planar arm (Table I's models)",
         [(runs, model) for model, runs in planar.items()], []),
    ):
        fig = Figure(figsize=(7, 4))
        ax = fig.add_subplot()
        for runs, label in groups:
            curves(ax, runs, label)
        for level, label in published:
            ax.axhline(level, color="gray", linestyle="--", label=label)
        ax.set(title=title, xlabel="environment frames (millions)", ylabel="deterministic evaluation return")
        ax.legend()
        fig.savefig(FIGURES / name, dpi=100, bbox_inches="tight")
        written.append(FIGURES / name)
    return written


def build(check: bool) -> int:
    pattern = re.compile(r"(<!-- table: (\w+) -->\n)((?:(?!<!-- ).)*?)(<!-- end -->)", flags=re.S)  # no marker inside
    stale = []
    for page in PAGES:
        text = page.read_text()
        names = [m.group(2) for m in pattern.finditer(text)]
        unknown = sorted(set(names) - set(TABLES))
        if unknown:
            raise SystemExit(f"{page.relative_to(ROOT)} names tables that results/build.py does not make: {unknown}")
        new = pattern.sub(lambda m: m.group(1) + TABLES[m.group(2)]() + "\n" + m.group(4), text)
        if new != text:
            stale.append(page)
            if not check:
                page.write_text(new)
        print(f"{page.relative_to(ROOT)}: {len(names)} tables {'differ from' if new != text and check else 'from'} the data")
    if check:
        if stale:
            print("run python results/build.py to rebuild them", file=sys.stderr)
        return 1 if stale else 0
    for path in figures():
        print(f"wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="compare the page's tables with the data; write nothing")
    sys.exit(build(parser.parse_args().check))
