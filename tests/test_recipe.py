"""recipes/ppo_centipede.py end to end on a tiny budget: outputs, resume, SIGKILL, seeds, errors."""

import re

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import gnnpolicy  # noqa: F401 (load_run, load_policy)
from gnnpolicy.training import hooks
from gnnpolicy.training import import_recipe, load_checkpoint
from gnnpolicy.training.checkpoint import save_checkpoint
from gnnpolicy.training.ppo_config import PPO_RESUME_KEYS
from conftest import last_wins

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "ppo_centipede.py"


def recipe():
    return import_recipe(RECIPE)


def tiny(run_dir, total=256, *extra):
    return last_wins(
        f"collector.total_frames={total}", "collector.frames_per_batch=128", "env.num_envs=2",
        "optim.minibatch_size=64", "optim.epochs=2", "eval.interval=128", "env.eval_envs=2",
        "eval.max_steps=20", "logger.checkpoint_interval=128", f"logger.dir={run_dir}",
        "optim.compile=false",  # compiling takes 30-60 s; tests/test_update.py checks the compiled step
        *extra,
    )


def scalars(run_dir, name):
    """Rows (frames, value) of a logged scalar such as ``eval/return_mean``."""
    root = Path(run_dir) / "logs" / "scalars"
    path = root / f"{name}.csv" if (root / f"{name}.csv").exists() else next(root.rglob(f"{name.split('/')[-1]}.csv"))
    with open(path) as f:
        return [(int(float(r[0])), float(r[1])) for r in csv.reader(f)]


@pytest.mark.parametrize("model,critic", [("ggnn", "mlp"), ("ggnn", "ggnn"), ("mlp", "mlp")])
def test_recipe_runs_and_writes_its_outputs(tmp_path, model, critic):
    summary = recipe().main(tiny(tmp_path, 256, f"model={model}", f"critic={critic}"))
    assert summary["frames"] == 256 and summary["model"] == model and summary["critic"] == critic
    assert summary["robot"] == "Centipede-6" and summary["env_kwargs"] == {"num_legs": 6}
    saved = json.loads((tmp_path / "summary.json").read_text())
    for key in ("eval_return_mean", "eval_return_std", "frames", "fps", "model", "env"):
        assert key in saved
    assert (tmp_path / "reward_curve.png").stat().st_size > 1000
    assert (tmp_path / "checkpoint.pt").exists()
    assert [f for f, _ in scalars(tmp_path, "eval/return_mean")] == [128, 256]
    assert len(scalars(tmp_path, "train/loss_objective")) == 2
    # the final evaluation logs its falls and saturation as the training ones do, and the summary keeps them
    assert sorted(saved["eval_diagnostics"]) == ["action_saturation", "falls"]
    assert scalars(tmp_path, "eval/falls")[-1] == (256, saved["eval_diagnostics"]["falls"])


def test_resume_with_more_frames_goes_on_without_an_lr_jump(tmp_path):
    r = recipe()
    first = r.main(tiny(tmp_path, 384, "collector.total_frames=384"))
    # A row logged after the checkpoint, as by a run killed before its next checkpoint.
    log = next((tmp_path / "logs" / "scalars").rglob("loss_objective.csv"))
    with open(log, "a") as f:
        f.write("512,999.0\n")
    # The run ended with its rate at 0: going on needs a rate.
    with pytest.raises(ValueError, match="learning rate reached 0 at its 384 frames; pass optim.lr=X"):
        r.main([f"resume={tmp_path}", "collector.total_frames=768"])
    summary = r.main([f"resume={tmp_path}", "collector.total_frames=768", "optim.lr=0.0001"])
    assert summary["frames"] == 768 and summary["first_losses"] == first["first_losses"]  # the run's, not the resume's
    rows = scalars(tmp_path, "train/loss_objective")
    assert [f for f, _ in rows] == [128, 256, 384, 512, 640, 768] and 999.0 not in [v for _, v in rows]
    lrs = [v for _, v in scalars(tmp_path, "train/lr")]
    assert lrs[3] == pytest.approx(1e-4) and lrs[3:] == sorted(lrs[3:], reverse=True)
    assert [f for f, _, _ in summary["curve"]] == [128, 256, 384, 512, 640, 768]
    assert load_checkpoint(tmp_path)["frames"] == 768


def test_a_moved_run_resumes_in_its_new_folder_and_says_so(tmp_path, capsys):
    r = recipe()
    r.main(tiny(tmp_path / "old", 256, "optim.anneal_lr=false"))
    (tmp_path / "old").rename(tmp_path / "new")
    with pytest.raises(SystemExit) as checked:
        r.main([f"resume={tmp_path / 'new'}", "collector.total_frames=384", "--check"])
    out = capsys.readouterr().out
    assert checked.value.code == 0 and f"dir: {tmp_path / 'new'}\n" in out and "resumed with" not in out
    with pytest.raises(ValueError, match="a resumed run goes on in its own folder; give one of them"):
        r.main([f"resume={tmp_path / 'new'}", f"logger.dir={tmp_path / 'other'}"])
    assert r.main([f"resume={tmp_path / 'new'}", "collector.total_frames=384"])["frames"] == 384
    assert load_checkpoint(tmp_path / "new")["config"]["logger"]["dir"] == str(tmp_path / "new")
    assert not (tmp_path / "old").exists()


def test_a_killed_and_resumed_run_logs_what_an_uninterrupted_run_logs(tmp_path, killed_after_checkpoint):
    """The envs' physics, generators and episodes in progress, the sampler and the lr schedule
    are all restored: the resumed run's losses equal an uninterrupted run's, bit for bit."""
    r = recipe()
    args = tiny(tmp_path / "whole", 640)
    r.main(args)

    with killed_after_checkpoint(256):
        r.main(tiny(tmp_path / "killed", 640))
    r.main([f"resume={tmp_path / 'killed'}"])
    assert load_checkpoint(tmp_path / "killed")["frames"] == 640
    for name in ("train/loss_objective", "train/loss_critic", "train/episode_reward", "train/lr", "eval/return_mean",
                 "train/explained_variance", "train/action_scale", "train/episode_length", "train/falls"):
        assert scalars(tmp_path / "killed", name) == scalars(tmp_path / "whole", name), name


def test_a_checkpoint_holds_what_resuming_needs_and_old_ones_are_refused(tmp_path):
    r = recipe()
    r.main(tiny(tmp_path / "run", 128))
    checkpoint = load_checkpoint(tmp_path / "run")
    assert set(checkpoint) == {*PPO_RESUME_KEYS, "first_losses"}  # the summary's, not needed to resume
    del checkpoint["env_state"]  # as in a checkpoint of the earlier format
    torch.save(checkpoint, tmp_path / "run" / "checkpoint.pt")
    with pytest.raises(ValueError, match=r"written by an older version of this recipe \(it has no \['env_state'\]\)"):
        r.main([f"resume={tmp_path / 'run'}", "collector.total_frames=256"])


def test_resume_refuses_to_change_the_networks(tmp_path):
    r = recipe()
    r.main(tiny(tmp_path, 128))
    with pytest.raises(ValueError, match=r"cannot change on resume: actor_kwargs.hidden_size: 64, now 32$"):  # the entry, by name
        r.main([f"resume={tmp_path}", "collector.total_frames=256", "optim.lr=0.0001", "ggnn.hidden_size=32"])
    with pytest.raises(ValueError, match=r"env_kwargs.num_legs \(env.legs\): 6, now 8"):  # with the key that sets it
        r.main([f"resume={tmp_path}", "collector.total_frames=256", "optim.lr=0.0001", "env.legs=8"])
    r.main(tiny(tmp_path / "cp", 128, "env.disabled=true"))
    with pytest.raises(ValueError, match=r"env_kwargs.disabled_legs \(env.disabled\): \[0, 1\], now None"):  # either way
        r.main([f"resume={tmp_path / 'cp'}", "collector.total_frames=256", "optim.lr=0.0001", "env.disabled=false"])


def test_the_benchmarks_run_on_a_recipe_run(tmp_path):
    recipe().main(tiny(tmp_path / "run", 128))
    out = subprocess.run([sys.executable, "benchmarks/walk_distance.py", str(tmp_path / "run"), "--episodes", "2"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "Centipede-6, ggnn policy, 128 frames, 2 deterministic episodes" in out.stdout
    out = subprocess.run([sys.executable, "benchmarks/ppo_phases.py", "--iterations", "1", "collector.frames_per_batch=128",
                          "env.num_envs=2", "optim.compile=false"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "# Centipede-6, actor ggnn, critic mlp, 2 envs, 128 frames per batch" in out.stdout


def test_best_policy_final_evaluation_and_diagnostics(tmp_path):
    r = recipe()
    sizes = []
    evaluate = hooks.evaluate_episodes

    unchanged = []

    def counting_evaluate(env, policy, **kwargs):
        sizes.append(env.batch_size[0])
        before = env.normalizer.count.clone()
        out = evaluate(env, policy, **kwargs)
        unchanged.append(env.normalizer.frozen and torch.equal(env.normalizer.count, before))
        return out

    hooks.evaluate_episodes = counting_evaluate
    built, build_env = [], r.build_env
    r.build_env = lambda *args, **kwargs: built.append(build_env(*args, **kwargs)) or built[-1]
    try:
        summary = r.main(tiny(tmp_path, 512, "eval.final_episodes=3"))
    finally:
        hooks.evaluate_episodes, r.build_env = evaluate, build_env
    assert sizes == [2, 2, 2, 3, 3], "3 evaluations on env.eval_envs; the final and the best policy on eval.final_episodes"
    assert summary["eval_episodes"] == 3 and summary["eval_episodes_during_training"] == 2
    training = [m for _, m, _ in summary["curve"][:-1]]
    best = load_checkpoint(tmp_path / "best.pt")
    assert best["eval_return_mean"] == summary["best_eval_return_mean"] and best["frames"] == summary["best_eval_frames"]
    if summary["best_eval_frames"] == 512:  # the final policy scored at least the best one's
        assert summary["eval_return_mean"] == summary["best_eval_return_mean"]
    else:
        assert best["frames"] == summary["curve"][training.index(max(training))][0]
        assert summary["best_eval_return_mean"] > summary["eval_return_mean"]
    # No evaluation changes the statistics it evaluates with.
    assert all(unchanged) and len(unchanged) == 5
    assert built[-1].normalizer.frozen
    with pytest.raises(ValueError, match=r"holds a policy \(best.pt\), not a training state"):
        r.main([f"resume={tmp_path / 'best.pt'}", "collector.total_frames=1024"])
    run = gnnpolicy.load_run(tmp_path, checkpoint="best.pt")
    for key, value in best["actor"].items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(run.actor.state_dict()[key], value)
    for name in ("train/explained_variance", "train/action_scale", "train/episode_length", "train/falls"):
        assert len(scalars(tmp_path, name)) >= 1, name
    assert all(v <= 1.0 for _, v in scalars(tmp_path, "train/explained_variance"))


def test_help_lists_every_key_with_its_default_and_a_doc_line(capsys):
    r = recipe()
    with pytest.raises(SystemExit) as exit_info:
        r.main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    from gnnpolicy.training import flat_keys, parse_overrides

    for key in flat_keys(parse_overrides(r.Config, [])):
        line = next((line for line in text.splitlines() if line.strip().startswith(f"{key}=")), None)
        assert line is not None, f"--help does not list {key}"
        assert len(line.split(None, 1)) == 2, f"--help gives {key} no doc line"
    assert "env.legs=6" in text and "collector.total_frames=1000000" in text
    assert "optim.compile=null" in text  # typed as it is given
    # what the recipe is and reproduces comes first, before its keys
    assert text.startswith("PPO with a gated graph network") and "Reproduces Rusinov's experiment 1" in text


def test_help_runs_as_a_script():
    out = subprocess.run([sys.executable, str(RECIPE), "--help"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "model='ggnn'" in out.stdout


def test_default_run_folder_is_the_one_the_readme_names(tmp_path, monkeypatch):
    readme = (ROOT / "README.md").read_text()
    (named,) = set(re.findall(r"runs/ppo_centipede/[\w.-]+/", readme))
    monkeypatch.chdir(tmp_path)
    r = recipe()
    args = [a for a in tiny(tmp_path, 128) if not a.startswith("logger.dir=")]
    r.main(args)
    assert (tmp_path / named / "summary.json").exists()
    # The same command again refuses to write into that run.
    with pytest.raises(ValueError, match="is not empty: pass resume="):
        r.main(args)


def test_a_run_that_fails_at_start_up_leaves_no_folder(tmp_path):
    r = recipe()
    for bad in ("logger.backend=foo", "policy.distribution=beta", "env.legs=3", "device=tpu", "eval.final_episodes=0"):
        with pytest.raises(ValueError):
            r.main(tiny(tmp_path / "run", 128, bad))
        assert not (tmp_path / "run").exists(), bad


@pytest.mark.parametrize("fails_in", ["import", "__init__", "to_tensor"])
def test_eval_video_without_ffmpeg_is_refused_before_the_run_starts(tmp_path, monkeypatch, fails_in):
    """Without FFmpeg torchcodec fails at import (before 1.0), when an encoder is made (1.0) or
    when it encodes: the check must import, make one and encode. A stand-in torchcodec, so that
    the test needs neither torchcodec nor FFmpeg."""
    import types

    def no_ffmpeg(*args, **kwargs):
        raise RuntimeError("Could not load libtorchcodec. Likely causes:\n  1. FFmpeg is not properly installed")

    class NoFFmpeg:
        def __init__(self, *args, **kwargs):
            if fails_in == "__init__":
                no_ffmpeg()

        to_tensor = to_file = staticmethod(no_ffmpeg)

    encoders = types.ModuleType("torchcodec.encoders")
    if fails_in == "import":
        encoders.__getattr__ = lambda name: no_ffmpeg()
    else:
        encoders.VideoEncoder = NoFFmpeg
    monkeypatch.setitem(sys.modules, "torchcodec", types.ModuleType("torchcodec"))
    monkeypatch.setitem(sys.modules, "torchcodec.encoders", encoders)
    with pytest.raises(ValueError, match=r"eval.video=true.*FFmpeg's shared libraries .*apt-get install ffmpeg"
                                         r".*FFmpeg is not properly installed"):
        recipe().main(tiny(tmp_path / "run", 128, "eval.video=true"))
    assert not (tmp_path / "run").exists()


def test_any_leg_count_and_a_small_disabled_robot(tmp_path):
    r = recipe()
    summary = r.main(tiny(tmp_path / "16", 128, "env.legs=16"))
    assert summary["robot"] == "Centipede-16" and summary["frames"] == 128
    summary = r.main(tiny(tmp_path / "cp4", 128, "env.legs=4", "env.disabled=true"))
    assert summary["robot"] == "CpCentipede-4"
    assert load_checkpoint(tmp_path / "cp4")["agent"]["env_kwargs"] == {"num_legs": 4, "disabled_legs": [0, 1]}


def test_training_episode_returns_are_logged_and_plotted(tmp_path):
    summary = recipe().main(tiny(tmp_path, 256))
    assert summary["train_curve"], "a short run still has a training curve"
    assert [f for f, _ in scalars(tmp_path, "train/episode_reward")] == [f for f, _, _ in summary["train_curve"]]


def test_an_mlp_policy_with_a_ggnn_critic_uses_the_ggnn_sizes(tmp_path):
    recipe().main(tiny(tmp_path, 128, "model=mlp", "critic=ggnn", "ggnn.hidden_size=16", "mlp.hidden_sizes=[32,32]"))
    checkpoint = load_checkpoint(tmp_path)
    assert checkpoint["agent"]["critic_kwargs"]["hidden_size"] == 16
    assert checkpoint["critic"]["module.ggnn.propagation.gru.weight_hh"].shape[-1] == 16
    assert checkpoint["actor"]["module.0.module.net.0.weight"].shape[0] == 32


def test_load_run_rebuilds_the_run(tmp_path):
    from gnnpolicy.training import evaluate

    recipe().main(tiny(tmp_path, 128, "env.normalize=node_type"))
    run = gnnpolicy.load_run(tmp_path, num_envs=2, seed=3)
    assert run.frames == 128 and run.config["env"]["normalize"] == "node_type"
    assert run.normalizer.frozen and run.normalizer.count.sum() > 0
    assert evaluate(run.env, run.actor, max_steps=5).shape == (2,)
    env8 = gnnpolicy.make_env("gnnpolicy/Centipede-8-v0", num_envs=2, normalize="node_type")
    actor8 = gnnpolicy.load_policy(tmp_path, env8)
    assert actor8(env8.reset())["action"].shape == (2, 22)
    torch.testing.assert_close(env8.normalizer.mean, run.normalizer.mean)  # per type: carried as is


def test_same_seed_same_first_losses(tmp_path):
    r = recipe()
    a = r.main(tiny(tmp_path / "a", 128))
    b = r.main(tiny(tmp_path / "b", 128))
    c = r.main(tiny(tmp_path / "c", 128, "seed=1"))
    assert a["first_losses"] == b["first_losses"]
    assert a["first_losses"] != c["first_losses"]


def test_drop_scalars_after(tmp_path):
    from gnnpolicy.training import drop_scalars_after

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
    with pytest.raises(ValueError, match="unknown override key 'env.legz'; did you mean env.legs\\? \\(every key: the recipe's --help\\)"):
        r.main(["env.legz=8"])
    with pytest.raises(ValueError, match="unknown override key 'envs.legs'; did you mean env.legs\\?"):
        r.main(["envs.legs=8"])
    with pytest.raises(ValueError, match="unknown override key 'wheels'; allowed keys: .*env.legs"):
        r.main(["wheels=8"])
    with pytest.raises(ValueError, match="seed given 2 times \\(seed=1 seed=2\\): give each key once"):
        r.main(["seed=1", "seed=2", f"logger.dir={tmp_path}"])
    for given in ("env.disabled=yes", "logger.backend=on", "env.normalize=off"):  # YAML would read each as a boolean
        with pytest.raises(ValueError, match=f"{given}: YAML reads .* as a boolean; write true or false"):
            r.main([given, f"logger.dir={tmp_path}"])
    with pytest.raises(ValueError, match="optim is a section of keys"):  # not read as a boolean
        r.main(["optim=off"])
    with pytest.raises(ValueError, match="unknown flag '--chek'; did you mean --check\\?"):
        r.main(["--chek"])
    assert not any(tmp_path.iterdir())  # each refused before anything was written
    with pytest.raises(ValueError, match="bad override value for 'collector.total_frames'"):
        r.main(["collector.total_frames=lots"])
    with pytest.raises(ValueError, match="overrides are key=value"):
        r.main(["--legs"])


def test_recipe_on_a_disabled_centipede_8(tmp_path):
    summary = recipe().main(tiny(tmp_path, 128, "env.legs=8", "env.disabled=true", "env.normalize=node_type"))
    assert summary["robot"] == "CpCentipede-8" and summary["frames"] == 128
    checkpoint = load_checkpoint(tmp_path)
    assert checkpoint["normalizer"]["mean"].shape[0] == 6  # one row per node type
    assert checkpoint["actor"]["module.0.module.log_std"].shape == (6,)


def test_two_collector_workers_train_on_one_set_of_statistics_and_resume(tmp_path):
    r = recipe()
    overrides = tiny(tmp_path, 256, "collector.workers=2", "env.num_envs=4")
    summary = r.main(overrides)
    assert summary["frames"] == 256
    assert len(scalars(tmp_path, "train/loss_objective")) == 2
    checkpoint = load_checkpoint(tmp_path / "checkpoint.pt")
    # Both workers' robots (4 in all: 256 steps and at least 4 resets) went into the one set of statistics.
    assert checkpoint["normalizer"]["count"].min() >= 256 + 4
    assert checkpoint["env_state"] is None  # resuming with workers is not exact (docs)
    torch.manual_seed(0)
    untrained = r.build(r.config(overrides), torch.device("cpu"))
    untrained.eval_env.close()
    assert any(not torch.equal(checkpoint["actor"][k], v) for k, v in untrained.actor.state_dict().items())
    summary = r.main([f"resume={tmp_path}", "collector.total_frames=384", "optim.lr=0.0001"])
    assert summary["frames"] == 384
    assert [f for f, _ in scalars(tmp_path, "train/loss_objective")] == [128, 256, 384]
    # The saved statistics went on (not restarted) and the workers' new 128 frames went into them.
    resumed = load_checkpoint(tmp_path / "checkpoint.pt")
    assert resumed["normalizer"]["count"].min() >= checkpoint["normalizer"]["count"].max() + 128


def test_bad_worker_counts_are_refused(tmp_path):
    with pytest.raises(ValueError, match="collector.workers=3: must be at least 1 and divide env.num_envs"):
        recipe().main(tiny(tmp_path, 256, "collector.workers=3"))


def test_the_recipe_runs_on_whatever_device_exists(tmp_path):
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    summary = recipe().main(tiny(tmp_path, 128, "device=auto"))
    assert summary["device"].startswith(expected)
    run = gnnpolicy.load_run(tmp_path, device="cpu")  # a run trained on either device loads on the CPU
    assert all(p.device.type == "cpu" for p in run.actor.parameters())


def test_resume_refuses_a_checkpoint_that_would_run_code(tmp_path, capfd):
    import pickle

    class Payload:
        def __reduce__(self):
            return (print, ("this ran",))

    with open(tmp_path / "checkpoint.pt", "wb") as f:
        pickle.dump({"config": Payload()}, f)
    with pytest.raises(ValueError, match="must not run code"):
        recipe().main([f"resume={tmp_path}"])
    assert "this ran" not in capfd.readouterr().out


def test_a_checkpoint_is_written_every_interval_from_the_first(tmp_path):
    saved = []
    save = hooks.save_checkpoint

    def recording_save(state, path):
        if Path(path).name == "checkpoint.pt":
            saved.append(state["frames"])
        return save(state, path)

    hooks.save_checkpoint = recording_save
    try:
        recipe().main(tiny(tmp_path, 512, "logger.checkpoint_interval=256"))
    finally:
        hooks.save_checkpoint = save
    assert saved == [256, 512, 512], "every 256 frames, the last batch, and once more after the final evaluation"


def test_the_target_kl_stop_ends_an_iterations_epochs(tmp_path):
    recipe().main(tiny(tmp_path, 384, "optim.target_kl=1e-9", "optim.epochs=3"))
    epochs, kls = [v for _, v in scalars(tmp_path, "train/epochs")], [v for _, v in scalars(tmp_path, "train/kl_approx")]
    assert 1.0 in epochs, "an epoch's KL above the target ends the iteration after that epoch"
    assert all(kl > 1e-9 for e, kl in zip(epochs, kls) if e < 3), "it stopped early only past the target"
    recipe().main(tiny(tmp_path / "off", 256, "optim.target_kl=0", "optim.epochs=3"))
    assert [v for _, v in scalars(tmp_path / "off", "train/epochs")] == [3.0, 3.0]


def test_the_reward_scale_scales_the_critics_targets_not_the_policy_objective(tmp_path):
    one_step = ("optim.minibatch_size=128", "optim.epochs=1")  # the first losses: one minibatch, before any step
    scaled = recipe().main(tiny(tmp_path / "a", 128, "loss.reward_scale=0.1", *one_step))["first_losses"]
    plain = recipe().main(tiny(tmp_path / "b", 128, "loss.reward_scale=1.0", *one_step))["first_losses"]
    # Advantages are normalised: the objective is the same; the critic's squared error is about
    # 100x smaller (its first predictions are near 0, its targets 10x smaller).
    assert scaled[0] == pytest.approx(plain[0], rel=1e-3, abs=1e-6)
    assert scaled[1] == pytest.approx(plain[1] / 100, rel=0.2)


def test_a_run_stopped_after_its_last_checkpoint_finishes_on_resume(tmp_path):
    """Killed during its final evaluation: the checkpoint holds every frame, summary.json is not
    written; resuming at the same total finishes the run, and a finished run refuses it."""
    r = recipe()
    first = r.main(tiny(tmp_path, 256))
    (tmp_path / "summary.json").unlink()
    summary = r.main([f"resume={tmp_path}"])
    assert summary["frames"] == 256 and (tmp_path / "summary.json").exists()
    assert summary["eval_return_mean"] == pytest.approx(first["eval_return_mean"])  # the same final policy and episodes
    with pytest.raises(ValueError, match="the run already has 256 frames; pass collector.total_frames=N"):
        r.main([f"resume={tmp_path}"])


def test_a_signal_stops_after_the_batch_with_its_checkpoint_and_exits_128_plus_it(tmp_path):
    """A stopped run is told apart from a finished one (128 + the signal, as a shell reports it),
    its last batch is checkpointed, and resume= finishes it (SIGTERM, 143: tests/test_faults.py)."""
    sig, status = signal.SIGINT, 130
    run = tmp_path / "stopped"
    args = tiny(run, 100_000, "eval.interval=1000000", "logger.checkpoint_interval=1000000")
    proc = subprocess.Popen([sys.executable, str(RECIPE), *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    deadline = time.time() + 240
    while time.time() < deadline and not (run / "logs" / "scalars" / "train" / "loss_objective.csv").exists():
        assert proc.poll() is None, "the recipe exited early"
        time.sleep(0.2)
    os.kill(proc.pid, sig)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == status and f"stopped (received {sig.name})" in out and f"resume={run}" in out
    saved = load_checkpoint(run)["frames"]
    assert saved >= 128 and saved % 128 == 0, "the checkpoint is of the last whole batch"
    resumed = recipe().main([f"resume={run}", f"collector.total_frames={saved + 128}", "optim.lr=0.0001"])
    assert resumed["frames"] == saved + 128


def test_a_constant_learning_rate_stays_constant(tmp_path):
    recipe().main(tiny(tmp_path, 384, "optim.anneal_lr=false", "optim.lr=0.0002"))
    assert [v for _, v in scalars(tmp_path, "train/lr")] == [0.0002] * 3


def test_summary_json_is_strict_and_one_episodes_std_is_0(tmp_path):
    """jq and JavaScript reject a bare NaN; the population's std (numpy's) of one episode is 0."""
    recipe().main(tiny(tmp_path, 128, "env.eval_envs=1", "eval.final_episodes=1"))
    text = (tmp_path / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    summary = json.loads(text)
    assert summary["eval_return_std"] == 0.0 and all(std == 0.0 for _, _, std in summary["curve"])


def test_a_loss_that_goes_non_finite_stops_the_run_before_its_checkpoint(tmp_path, monkeypatch):
    """The guard after each batch's updates: a NaN loss at the second batch stops the run there,
    naming the entry and the frames; the checkpoint is the first batch's."""
    from gnnpolicy.training import ppo
    from gnnpolicy.training.guard import NonFiniteError

    scalars, calls = ppo.PPOIteration.scalars, []

    def poisoned(self):
        out = scalars(self)
        calls.append(1)
        return {**out, "train/loss_critic": float("nan")} if len(calls) == 2 else out

    monkeypatch.setattr(ppo.PPOIteration, "scalars", poisoned)
    with pytest.raises(NonFiniteError, match=r"train/loss_critic is nan at 256 frames"):
        recipe().main(tiny(tmp_path, 384))
    assert load_checkpoint(tmp_path)["frames"] == 128 and not (tmp_path / "summary.json").exists()


def test_a_run_whose_numbers_go_non_finite_stops_and_keeps_its_last_good_checkpoint(tmp_path):
    """A checkpoint whose weights hold a NaN resumes into NaN losses: the run stops at that batch,
    naming the entry and the frames, and writes nothing over its checkpoint, best.pt or summary."""
    from gnnpolicy.training.guard import NonFiniteError

    r = recipe()
    r.main(tiny(tmp_path, 128))
    checkpoint = load_checkpoint(tmp_path)
    name = next(k for k, v in checkpoint["actor"].items() if torch.is_floating_point(v) and v.numel() > 1)
    checkpoint["actor"][name].view(-1)[0] = float("nan")
    save_checkpoint(checkpoint, tmp_path / "checkpoint.pt")  # a NaN that training made: its checksum holds
    before = {f: (tmp_path / f).read_bytes() for f in ("checkpoint.pt", "summary.json")}
    best = load_checkpoint(tmp_path / "best.pt")["actor"]
    with pytest.raises(NonFiniteError, match=r"the checkpoint's actor\.\S+ has non-finite entries: the run cannot go on"):
        r.main([f"resume={tmp_path}", "collector.total_frames=256", "optim.lr=0.0001"])
    assert {f: (tmp_path / f).read_bytes() for f in before} == before
    # best.pt is written again on resume (from the checkpoint's best policy), never with the poisoned weights
    assert all(torch.equal(v, best[k]) for k, v in load_checkpoint(tmp_path / "best.pt")["actor"].items()
               if isinstance(v, torch.Tensor))


def test_a_collected_batch_that_goes_non_finite_stops_the_run_before_anything_of_it_is_written(tmp_path, monkeypatch):
    """A NaN reward in the second batch (a physics fault) stops the run as the batch arrives, before
    its episodes or losses are logged: the checkpoint is the first batch's and no row is at 256."""
    from gnnpolicy.envs.batched import BatchedMujocoEnv
    from gnnpolicy.training.guard import NonFiniteError

    output, steps = BatchedMujocoEnv._output, []

    def poisoned(self, obs, *, reward=None, **kwargs):
        if reward is not None:
            steps.append(1)
            if len(steps) == 100:  # the first batch is 64 steps, its evaluation 20; this is in the second batch
                reward = np.where(np.arange(len(reward)) == 1, np.nan, reward)
        return output(self, obs, reward=reward, **kwargs)

    monkeypatch.setattr(BatchedMujocoEnv, "_output", poisoned)
    with pytest.raises(NonFiniteError, match=r"the collected batch has non-finite entries in .*\('next', 'reward'\).* "
                                             r"at 256 frames"):
        recipe().main(tiny(tmp_path, 384))
    assert load_checkpoint(tmp_path)["frames"] == 128 and not (tmp_path / "summary.json").exists()
    assert [frames for frames, _ in scalars(tmp_path, "train/loss_critic")] == [128]


def test_a_command_prints_a_refusal_alone_and_a_bug_with_its_traceback(capsys):
    from gnnpolicy.training.config import refusing
    from gnnpolicy.training.run import run_command

    def refused():
        with refusing():
            raise ValueError("env.num_envs=0: must be at least 1")

    assert run_command(refused) == 1
    assert capsys.readouterr().err.strip() == "ValueError: env.num_envs=0: must be at least 1"

    def bug():
        with refusing():
            return {}["no such key"]

    with pytest.raises(KeyError):  # not a refusal: Python prints its traceback
        run_command(bug)


def test_an_evaluation_that_goes_non_finite_stops_the_run_before_it_is_logged(tmp_path, monkeypatch):
    from gnnpolicy.training.guard import NonFiniteError
    from gnnpolicy.training.hooks import Evaluation

    run, calls = Evaluation.run, []

    def poisoned(self, *args, **kwargs):
        calls.append(1)
        mean, std = run(self, *args, **kwargs)
        return (float("nan"), std) if len(calls) == 2 else (mean, std)

    monkeypatch.setattr(Evaluation, "run", poisoned)
    with pytest.raises(NonFiniteError, match=r"eval/return_mean is nan at 256 frames"):
        recipe().main(tiny(tmp_path, 384))
    assert load_checkpoint(tmp_path)["frames"] == 128
    assert [frames for frames, _ in scalars(tmp_path, "eval/return_mean")] == [128]


def test_a_run_killed_after_its_final_checkpoint_is_not_evaluated_again_on_resume(tmp_path):
    """The checkpoint written after the final evaluation holds it: a resume before the summary was
    written finishes with that evaluation, its curve's final point once."""
    r = recipe()
    first = r.main(tiny(tmp_path, 256))
    (tmp_path / "summary.json").unlink()  # killed between the last checkpoint and the summary
    again = r.main([f"resume={tmp_path}"])
    assert again["curve"] == first["curve"] and [p[0] for p in again["curve"]].count(256) == 1
    assert again["eval_return_mean"] == first["eval_return_mean"]
