"""recipes/ppo_reach.py end to end on a tiny budget: outputs, the encoder's own training, an exact
resume after a kill, and its errors."""

import json
from pathlib import Path

import pytest
import torch
from torchrl.objectives import ClipPPOLoss

from gnnpolicy.modules import reach_encoder, without_encoder
from gnnpolicy.training import load_run
from gnnpolicy.training import import_recipe, load_checkpoint

from test_recipe import scalars
from test_td3_recipe import CANNOT_RECORD
from conftest import last_wins

ROOT = Path(__file__).resolve().parents[1]


def recipe():
    return import_recipe(ROOT / "recipes" / "ppo_reach.py")


def tiny(run_dir, total=128, *extra):
    return last_wins(
        f"collector.total_frames={total}", "collector.frames_per_batch=64", "env.num_envs=2", "env.image_size=32",
        "env.threads=1", "optim.minibatch_size=32", "optim.epochs=2", "encoder.minibatch_size=32",
        "eval.interval=64", "env.eval_envs=2", "eval.max_steps=20", "eval.final_episodes=2",
        "logger.checkpoint_interval=64", f"logger.dir={run_dir}", *extra,
    )


def test_cnn_gn_runs_trains_its_encoder_and_writes_its_outputs(gl, tmp_path):
    summary = recipe().main(tiny(tmp_path))
    assert summary["frames"] == 128 and summary["model"] == "cnn-gn" and summary["task"] == "planar"
    saved = json.loads((tmp_path / "summary.json").read_text())
    held_out = saved["held_out"]
    assert 0 <= saved["success_rate"] <= 1 and held_out["episodes"] == 2
    assert held_out["encoder_mse"] > 0 and held_out["mean_predictor_mse"] > 0 and held_out["images"] > 0
    assert saved["fps"] > 0 and (tmp_path / "reward_curve.png").exists()
    assert [f for f, _ in scalars(tmp_path, "train/encoder_loss")] == [64, 128]
    checkpoint = load_checkpoint(tmp_path)
    assert {"encoder_training", "target_head"} <= set(checkpoint)
    # The checkpoint's actor is a whole policy, with the encoder the critic shares and its own steps trained.
    encoder_keys = [key for key in checkpoint["actor"] if ".encoder." in key]
    assert encoder_keys and checkpoint["encoder_training"]["optimizer"]["state"]
    run = load_run(tmp_path)
    loaded = dict(reach_encoder(run.actor).named_parameters())
    for key in encoder_keys:
        assert torch.equal(checkpoint["actor"][key], loaded[key.split(".encoder.")[-1]])
    run.env.close()


@pytest.mark.parametrize("model,task", [("gn", "arm"), ("mlp", "planar"), ("cnn-mlp-img", "arm")])
def test_the_baselines_run_on_both_tasks(gl, tmp_path, model, task):
    summary = recipe().main(tiny(tmp_path, 64, f"model={model}", f"env.task={task}"))
    assert summary["frames"] == 64 and summary["task"] == task
    checkpoint = load_checkpoint(tmp_path)
    assert checkpoint["agent"]["env_kwargs"]["pixels"] == model.startswith("cnn")
    assert ("encoder_training" in checkpoint) == model.startswith("cnn")
    assert ("encoder_mse" in summary["held_out"]) == model.startswith("cnn")


def test_a_killed_and_resumed_run_logs_what_an_uninterrupted_run_logs(gl, tmp_path, killed_after_checkpoint):
    """Physics, targets, episodes in progress, the encoder, its head and optimiser, the sampler
    and the generators are all restored: the resumed run's losses are the uninterrupted run's."""
    r = recipe()
    r.main(tiny(tmp_path / "whole", 192))

    with killed_after_checkpoint(64):
        r.main(tiny(tmp_path / "killed", 192))
    r.main([f"resume={tmp_path / 'killed'}"])
    assert load_checkpoint(tmp_path / "killed")["frames"] == 192
    for name in ("train/loss_objective", "train/loss_critic", "train/encoder_loss", "train/lr", "eval/return_mean"):
        assert scalars(tmp_path / "killed", name) == scalars(tmp_path / "whole", name), name
    whole, killed = load_checkpoint(tmp_path / "whole"), load_checkpoint(tmp_path / "killed")
    for key, value in whole["actor"].items():
        assert torch.equal(value, killed["actor"][key]), key


def test_bad_overrides_are_clear(tmp_path):
    r = recipe()
    with pytest.raises(ValueError, match="model='ggnn'; allowed: cnn-gn, cnn-mlp, cnn-mlp-img, gn, mlp"):
        r.main(tiny(tmp_path, 64, "model=ggnn"))
    with pytest.raises(ValueError, match="env.task='cube'; allowed: planar, arm"):
        r.main(tiny(tmp_path, 64, "env.task=cube"))
    with pytest.raises(ValueError, match="policy.output='shared' is an ablation of the graph models"):
        r.main(tiny(tmp_path, 64, "model=cnn-mlp", "policy.output=shared"))
    assert not (tmp_path / "checkpoint.pt").exists()


def test_the_table_study_runs_end_to_end_and_keeps_finished_runs(gl, tmp_path):
    study = import_recipe(ROOT / "recipes" / "reach_study.py")
    extra = [arg for arg in tiny(tmp_path, 128) if not arg.startswith(("logger.dir", "collector.total_frames"))]
    args = ["tasks=[planar]", "models=[cnn-gn,gn]", "seeds=[0]", "frames=128", "last_frames=64",
            f"dir={tmp_path / 'study'}", f"extra=[{','.join(extra)}]"]
    out = study.main(args)
    rows = {r["model"]: r for r in out["rows"]}
    assert set(rows) == {"cnn-gn", "gn"} and rows["gn"]["frames"] == [128]
    assert rows["cnn-gn"]["encoder_rmse_m"][0] > 0 and rows["gn"]["encoder_rmse_m"] == [None]
    assert tuple(rows["cnn-gn"]["paper"]) == (250, 22.7)
    table = (tmp_path / "study" / "table.md").read_text()
    assert "| planar | cnn-gn | 1 | 128 |" in table and "250 +- 22.7" in table
    assert (tmp_path / "study" / "planar.png").stat().st_size > 1000
    written = (tmp_path / "study" / "planar" / "gn-s0" / "summary.json").stat().st_mtime
    study.main(args)  # again: every run finished, none trained again
    assert (tmp_path / "study" / "planar" / "gn-s0" / "summary.json").stat().st_mtime == written
    # train=false: the finished runs only; a model without one is left out.
    partial = study.main(last_wins(*args, "seeds=[0,7]", "train=false", "models=[cnn-gn,gn,mlp]"))
    assert [(r["model"], r["seeds"]) for r in partial["rows"]] == [("cnn-gn", [0]), ("gn", [0])]
    assert not (tmp_path / "study" / "planar" / "gn-s7").exists()
    with pytest.raises(ValueError, match=r"models=\['ggnn'\]: allowed values are cnn-gn"):
        study.main(["models=[ggnn]"])
    with pytest.raises(ValueError, match="unknown override key"):
        study.main(["extra=[env.legs=6]"])


@pytest.mark.skipif(CANNOT_RECORD is not None, reason=str(CANNOT_RECORD))
def test_eval_video_shows_the_arm_from_the_scenes_camera(gl, tmp_path):
    from torchcodec.decoders import VideoDecoder

    summary = recipe().main(tiny(tmp_path, 64, "eval.video=true", "eval.max_steps=12"))
    decoder = VideoDecoder(summary["video"])
    assert 2 <= decoder.metadata.num_frames <= 13
    first = decoder[0]
    assert first.shape == (3, 240, 320) and first.float().std() > 5, "a rendered scene, not a blank frame"


def test_help_lists_the_keys(capsys):
    with pytest.raises(SystemExit):
        recipe().main(["--help"])
    out = capsys.readouterr().out
    for key in ("model", "env.task", "policy.input_models", "policy.output", "encoder.epochs", "optim.anneal_lr"):
        assert key in out


def test_the_recipes_loss_never_holds_the_encoder_and_reads_no_images(gl, tmp_path):
    r = recipe()
    cfg = r.config(tiny(tmp_path))
    run = r.build(cfg, torch.device("cpu"))
    encoder = {id(p) for p in reach_encoder(run.actor).parameters()}
    assert not encoder & {id(p) for group in run.optimizer.param_groups for p in group["params"]}
    with torch.no_grad():  # the env computes the features
        batch = run.env.rollout(4, run.policy, break_when_any_done=False)
        run.advantage(batch)
    # The PPO loss runs on a batch without any image: it reads the features only.
    out = run.loss_module(batch.exclude("pixels", ("next", "pixels")).reshape(-1))
    assert torch.isfinite(out["loss_objective"]) and torch.isfinite(out["loss_critic"])
    # It calls the networks as they are (functional=False); TorchRL's default form gives the same losses.
    assert not run.loss_module.functional
    functional = ClipPPOLoss(run.policy, without_encoder(run.critic), clip_epsilon=cfg.loss.clip_epsilon,
                             entropy_bonus=cfg.loss.entropy_coeff > 0, entropy_coeff=cfg.loss.entropy_coeff,
                             critic_coeff=cfg.loss.critic_coeff, loss_critic_type="l2", normalize_advantage=True)
    theirs = functional(batch.exclude("pixels", ("next", "pixels")).reshape(-1))
    for key in ("loss_objective", "loss_critic"):
        assert torch.equal(out[key], theirs[key]), key
    run.env.close()
    run.eval_env.close()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_an_image_model_trains_and_finishes_on_cuda(gl, tmp_path):
    """The networks on the GPU, the env on the CPU: the env's ImageFeatures sends the images to
    the encoder's device, the encoder's own step and the held-out evaluation move their data."""
    summary = recipe().main(tiny(tmp_path, 128, "device=cuda"))
    assert summary["device"].startswith("cuda") and summary["held_out"]["encoder_mse"] > 0


def test_a_reach_loss_that_goes_non_finite_stops_the_run_before_its_checkpoint(tmp_path, monkeypatch):
    from gnnpolicy.training import ppo
    from gnnpolicy.training.guard import NonFiniteError

    scalars_of, calls = ppo.PPOIteration.scalars, []

    def poisoned(self):
        out = scalars_of(self)
        calls.append(1)
        return {**out, "train/loss_objective": float("inf")} if len(calls) == 2 else out

    monkeypatch.setattr(ppo.PPOIteration, "scalars", poisoned)
    with pytest.raises(NonFiniteError, match=r"train/loss_objective is inf at 128 frames"):
        recipe().main(tiny(tmp_path, 192))
    assert load_checkpoint(tmp_path)["frames"] == 64 and not (tmp_path / "summary.json").exists()
