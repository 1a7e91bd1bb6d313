"""recipes/ppo_centipede.py end to end on a tiny budget: outputs, resume, SIGKILL, seeds, errors."""

import csv
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "ppo_centipede.py"


def recipe():
    spec = importlib.util.spec_from_file_location("ppo_centipede", RECIPE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their annotations through it
    spec.loader.exec_module(module)
    return module


def tiny(run_dir, total=256, *extra):
    return [
        f"collector.total_frames={total}", "collector.frames_per_batch=128", "env.num_envs=2",
        "optim.minibatch_size=64", "optim.epochs=2", "eval.interval=128", "env.eval_envs=2",
        "eval.max_steps=20", "logger.checkpoint_interval=128", f"logger.dir={run_dir}", *extra,
    ]


def scalars(run_dir, name):
    """Rows (frames, value) of a logged scalar such as ``eval/return_mean``."""
    path = next((Path(run_dir) / "logs" / "scalars").rglob(f"{name.split('/')[-1]}.csv"))
    with open(path) as f:
        return [(int(float(r[0])), float(r[1])) for r in csv.reader(f)]


@pytest.mark.parametrize("model,critic", [("ggnn", "mlp"), ("ggnn", "ggnn"), ("mlp", "mlp")])
def test_recipe_runs_and_writes_its_outputs(tmp_path, model, critic):
    summary = recipe().main(tiny(tmp_path, 256, f"model={model}", f"critic={critic}"))
    assert summary["frames"] == 256 and summary["model"] == model and summary["critic"] == critic
    assert summary["env"] == "gnnpolicy/Centipede-6-v0"
    saved = json.loads((tmp_path / "summary.json").read_text())
    for key in ("eval_return_mean", "eval_return_std", "frames", "fps", "model", "env"):
        assert key in saved
    assert (tmp_path / "reward_curve.png").stat().st_size > 1000
    assert (tmp_path / "checkpoint.pt").exists()
    assert [f for f, _ in scalars(tmp_path, "eval/return_mean")] == [128, 256]
    assert len(scalars(tmp_path, "train/loss_objective")) == 2


def test_resume_continues_the_frame_count(tmp_path):
    r = recipe()
    r.main(tiny(tmp_path, 256))
    # A row logged after the checkpoint, as by a run killed before its next checkpoint.
    log = next((tmp_path / "logs" / "scalars").rglob("loss_objective.csv"))
    with open(log, "a") as f:
        f.write("384,999.0\n")
    summary = r.main([f"resume={tmp_path}", "collector.total_frames=512"])
    assert summary["frames"] == 512
    rows = scalars(tmp_path, "train/loss_objective")
    assert [f for f, _ in rows] == [128, 256, 384, 512] and 999.0 not in [v for _, v in rows]
    assert [f for f, _, _ in summary["curve"]] == [128, 256, 384, 512]
    assert torch.load(tmp_path / "checkpoint.pt", weights_only=False)["frames"] == 512


def test_resume_a_run_from_before_the_critic_option(tmp_path):
    r = recipe()
    r.main(tiny(tmp_path, 128, "critic=ggnn"))
    checkpoint = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    del checkpoint["config"]["critic"]  # such runs had the actor's kind of critic
    torch.save(checkpoint, tmp_path / "checkpoint.pt")
    summary = r.main([f"resume={tmp_path}", "collector.total_frames=256"])
    assert summary["frames"] == 256 and summary["critic"] == "ggnn"


def test_same_seed_same_first_losses(tmp_path):
    r = recipe()
    a = r.main(tiny(tmp_path / "a", 128))
    b = r.main(tiny(tmp_path / "b", 128))
    c = r.main(tiny(tmp_path / "c", 128, "seed=1"))
    assert a["first_losses"] == b["first_losses"]
    assert a["first_losses"] != c["first_losses"]


def test_sigkill_loses_at_most_one_checkpoint_interval(tmp_path):
    run = tmp_path / "killed"
    args = tiny(run, 100_000) + ["eval.interval=1000000"]
    proc = subprocess.Popen([sys.executable, str(RECIPE), *args], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    checkpoint = run / "checkpoint.pt"
    deadline = time.time() + 240
    while time.time() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"the recipe exited early ({proc.returncode}): {proc.stderr.read()[-2000:]}")
        if checkpoint.exists() and torch.load(checkpoint, weights_only=False)["frames"] >= 256:
            break
        time.sleep(0.5)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    saved = torch.load(checkpoint, weights_only=False)["frames"]
    assert saved >= 256
    summary = recipe().main([f"resume={run}", f"collector.total_frames={saved + 128}"])
    assert summary["frames"] == saved + 128
    steps = [f for f, _ in scalars(run, "train/loss_objective")]
    assert steps == sorted(set(steps)), "each step is logged once, also across the kill"
    assert steps[-1] == saved + 128


def test_drop_scalars_after(tmp_path):
    from gnnpolicy.utils import drop_scalars_after

    (tmp_path / "scalars" / "train").mkdir(parents=True)
    (tmp_path / "scalars" / "train" / "fps.csv").write_text("128,1.0\n256,2.0\n384,3.0\n")
    (tmp_path / "scalars" / "eval.csv").write_text("128,5.0\n")
    assert drop_scalars_after(tmp_path, 256) == 1
    assert (tmp_path / "scalars" / "train" / "fps.csv").read_text() == "128,1.0\n256,2.0\n"
    assert (tmp_path / "scalars" / "eval.csv").read_text() == "128,5.0\n"


def test_bad_overrides_are_clear(tmp_path):
    r = recipe()
    with pytest.raises(ValueError, match="model='gcn' is not a model; allowed: ggnn, mlp"):
        r.main(tiny(tmp_path, 128, "model=gcn"))
    with pytest.raises(ValueError, match="critic='gcn' is not a model; allowed: ggnn, mlp"):
        r.main(tiny(tmp_path, 128, "critic=gcn"))
    with pytest.raises(ValueError, match="unknown override key 'env.legz'; allowed keys: .*env.legs"):
        r.main(["env.legz=8"])
    with pytest.raises(ValueError, match="bad override value for 'collector.total_frames'"):
        r.main(["collector.total_frames=lots"])
    with pytest.raises(ValueError, match="overrides are key=value"):
        r.main(["--legs"])


def test_recipe_on_a_disabled_centipede_8(tmp_path):
    summary = recipe().main(tiny(tmp_path, 128, "env.legs=8", "env.disabled=true", "env.normalize=node_type"))
    assert summary["env"] == "gnnpolicy/CpCentipede-8-v0" and summary["frames"] == 128
    checkpoint = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert checkpoint["normalizer"]["mean"].shape[0] == 6  # one row per node type
    assert checkpoint["actor"]["module.0.module.log_std"].shape == (6,)
