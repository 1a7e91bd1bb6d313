"""recipes/td3_centipede.py: end to end on a tiny budget, resume, the truncation targets, refusals."""

import csv
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import gnnpolicy
from gnnpolicy.training.logger import check_video
from gnnpolicy.training import import_recipe, load_checkpoint
from conftest import last_wins

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "td3_centipede.py"


def recipe():
    return import_recipe(RECIPE)


def tiny(run_dir, total=512, *extra):
    return last_wins(
        f"collector.total_frames={total}", "collector.frames_per_batch=128", "collector.init_random_frames=256",
        "env.num_envs=2", "buffer.batch_size=32", "optim.updates_per_frame=0.0625", "eval.interval=256",
        "env.eval_envs=2", "eval.max_steps=20", "eval.final_episodes=2", "logger.checkpoint_interval=256",
        "model=mlp", "mlp.hidden_sizes=[32,32]", "optim.compile=false", f"logger.dir={run_dir}", *extra,
    )


def scalars(run_dir, name):
    path = next((Path(run_dir) / "logs" / "scalars").rglob(f"{name}.csv"))
    with open(path) as f:
        return [(int(float(r[0])), float(r[1])) for r in csv.reader(f)]


def test_td3_recipe_trains_writes_its_outputs_and_resumes(tmp_path):
    summary = recipe().main(tiny(tmp_path, 512, "td3.gamma=0.5"))  # a horizon of 7 steps: 20-step evaluations check the Q estimate
    assert summary["frames"] == 512 and summary["model"] == "mlp" and summary["robot"] == "Centipede-6"
    # 2 random batches, then 8 updates after each batch of 128 frames from the one that brings the
    # buffer to 256 transitions on; the actor every second update.
    assert summary["updates"] == 24 and summary["actor_updates"] == 12
    for name in ("summary.json", "reward_curve.png", "checkpoint.pt", "best.pt"):
        assert (tmp_path / name).exists(), name
    assert [f for f, _ in scalars(tmp_path, "return_mean")] == [256, 512]
    assert [f for f, _ in scalars(tmp_path, "loss_qvalue")] == [256, 384, 512]
    # what explains a fall: the critic's estimate on the batch and on the evaluation episodes
    # beside their discounted return, the gradient norms, the evaluation's falls and saturation
    for name in ("q_value", "target_value", "grad_norm_qvalue", "grad_norm_actor"):
        assert [f for f, _ in scalars(tmp_path, name)] == [256, 384, 512], name
    for name in ("falls", "action_saturation"):  # the final evaluation's too, as the summary's eval_diagnostics
        assert [f for f, _ in scalars(tmp_path, f"eval/{name}")] == [256, 512], name
    assert scalars(tmp_path, "eval/falls")[-1][1] == summary["eval_diagnostics"]["falls"]
    for name in ("value_estimate", "discounted_return"):  # the training evaluations' only
        assert [f for f, _ in scalars(tmp_path, f"eval/{name}")] == [256], name
    assert all(0 <= v <= 1 for _, v in scalars(tmp_path, "eval/action_saturation"))
    assert summary["eval_episodes"] == 2 and "best_eval_return_mean" in summary
    assert load_checkpoint(tmp_path)["frames"] == 512

    best = gnnpolicy.load_run(tmp_path, checkpoint="best.pt")  # the policy file rebuilds a TD3 actor
    action = best.actor(best.env.reset())["action"]
    assert action.shape == (1, 16) and action.abs().max() <= 1

    # Resume: the buffer is refilled (256 frames of the restored policy) before the updates go on.
    resumed = recipe().main([f"resume={tmp_path}", "collector.total_frames=1024"])
    assert resumed["frames"] == 1024
    steps = [f for f, _ in scalars(tmp_path, "loss_qvalue")]
    assert steps == [256, 384, 512, 768, 896, 1024], "no updates while the buffer refills (at 640)"
    assert resumed["updates"] == 48
    eval_steps = [f for f, _ in scalars(tmp_path, "return_mean")]
    assert eval_steps == sorted(set(eval_steps)) and eval_steps[-1] == 1024


def test_td3_recipe_with_ggnn_networks(tmp_path):
    summary = recipe().main(tiny(tmp_path, 384, "model=ggnn", "ggnn.hidden_size=16", "ggnn.num_steps=1",
                                 "ggnn.critic_steps=1", "td3.output_stage=linear", "td3.activation=relu"))
    assert summary["updates"] == 16  # after the batches that end at 256 and 384 frames
    saved = load_checkpoint(tmp_path)
    assert saved["agent"]["algorithm"] == "td3" and saved["agent"]["actor_kwargs"]["output_stage"] == "linear"
    run = gnnpolicy.load_run(tmp_path)
    tensors = {key: value for key, value in saved["critic"].items() if isinstance(value, torch.Tensor)}
    assert tensors
    for key, value in tensors.items():  # the first trained Q network, not the untrained module
        assert torch.equal(run.critic.state_dict()[key], value)
        assert torch.equal(value, saved["loss"][f"qvalue_network_params.{key}"][0])


def ggnn_run(tmp_path, compile):
    """The recipe's tiny GGNN run with target-policy noise off (compiled random numbers differ
    from eager ones), built from seed 0."""
    r = recipe()
    overrides = tiny(tmp_path, 512, "model=ggnn", "ggnn.hidden_size=16", "ggnn.num_steps=1", "ggnn.critic_steps=1",
                     "td3.policy_noise=0", f"optim.compile={str(compile).lower()}")
    torch.manual_seed(0)
    return r.build(r.config(overrides), torch.device("cpu"))


def assert_same_state(loss, reference, **tolerance):
    """The same parameters and target parameters (``state_dict``: the targets are buffers)."""
    ours, theirs = loss.state_dict(), reference.state_dict()
    assert ours.keys() == theirs.keys()
    for key in ours:
        torch.testing.assert_close(ours[key], theirs[key], **tolerance, msg=lambda m: f"{key}: {m}")


def test_the_remedies_layer_norm_in_the_q_networks_and_the_actors_own_rate(tmp_path, capsys):
    summary = recipe().main(tiny(tmp_path, 384, "td3.critic_layer_norm=true", "optim.actor_lr=1e-4"))
    assert summary["updates"] == 16
    saved = load_checkpoint(tmp_path)
    assert saved["agent"]["actor_kwargs"]["critic_layer_norm"] is True
    assert [g["lr"] for g in saved["stepper"]["optimizer_actor"]["param_groups"]] == [1e-4]
    assert [g["lr"] for g in saved["stepper"]["optimizer_critic"]["param_groups"]] == [3e-4]
    run = gnnpolicy.load_run(tmp_path)  # the spec rebuilds the Q network with its LayerNorms
    norms = [m for m in run.critic.modules() if isinstance(m, torch.nn.LayerNorm)]
    assert len(norms) == 2 and all(torch.equal(run.critic.state_dict()[k], v) for k, v in saved["critic"].items()
                                   if isinstance(v, torch.Tensor))
    with pytest.raises(ValueError, match="td3.critic_layer_norm=true applies to MLP Q networks; critic='ggnn'"):
        recipe().main(tiny(tmp_path / "no", 384, "model=ggnn", "td3.critic_layer_norm=true"))
    assert not (tmp_path / "no").exists()
    with pytest.raises(ValueError, match="td3.critic_layer_norm: True, now False"):  # a key recorded only when on
        recipe().start([f"resume={tmp_path}", "collector.total_frames=512", "td3.critic_layer_norm=false"])
    # a rate given on resume is the one the resumed run trains at (Adam's saved state brings the old one back)
    resumed = recipe().main([f"resume={tmp_path}", "collector.total_frames=512", "optim.actor_lr=5e-5", "td3.tau=0.01"])
    assert resumed["frames"] == 512
    out = capsys.readouterr().out
    assert "resumed with td3.tau: 0.005 -> 0.01; optim.actor_lr: 0.0001 -> 5e-05" in out  # every changed key is said
    assert "the actor's learning rate is now 5e-05 (it was 0.0001)" in out
    rates = load_checkpoint(tmp_path)["stepper"]
    assert [g["lr"] for g in rates["optimizer_actor"]["param_groups"]] == [5e-5]
    assert [g["lr"] for g in rates["optimizer_critic"]["param_groups"]] == [3e-4]


def test_the_compiled_td3_steps_match_the_eager_steps(tmp_path):
    """Four updates (two actor and target steps) of the recipe's GGNN run on the same batches,
    eager and compiled: the same losses, parameters and target parameters to float32 rounding."""
    from types import SimpleNamespace

    eager, compiled = ggnn_run(tmp_path, False), ggnn_run(tmp_path, True)
    compiled.loss.load_state_dict(eager.loss.state_dict())
    with torch.no_grad():
        batches = eager.env.rollout(32, eager.actor, break_when_any_done=False).reshape(-1).split(16)
    initial = {key: value.clone() for key, value in eager.loss.state_dict().items()}
    outs = {}
    for name, run in (("eager", eager), ("compiled", compiled)):
        trainer = SimpleNamespace(loss_module=run.loss, replay_buffer=None, clip_norm=None)
        outs[name] = [run.stepper.step(trainer, batch.clone()) for batch in batches]
    assert eager.stepper.actor_updates == compiled.stepper.actor_updates == 2
    for e, c in zip(outs["eager"], outs["compiled"], strict=True):
        torch.testing.assert_close(c["loss_qvalue"], e["loss_qvalue"], rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(c["loss_actor"], e["loss_actor"], rtol=1e-4, atol=1e-5)
    assert_same_state(compiled.loss, eager.loss, rtol=1e-4, atol=1e-5)
    moved = [key for key, value in eager.loss.state_dict().items() if not torch.equal(value, initial[key])]
    assert any(key.startswith("target_actor") for key in moved) and any(key.startswith("target_qvalue") for key in moved)
    assert any(key.startswith("actor_network") for key in moved) and any(key.startswith("qvalue") for key in moved)
    for run in (eager, compiled):
        run.env.close()
        run.eval_env.close()


def test_the_stepper_does_what_torchrls_stepper_and_loss_did_with_prioritised_replay(tmp_path):
    """TD3Stepper with FirstCriticTD3Loss against TorchRL's TD3OptimizationStepper with TorchRL's
    TD3Loss and a target update after every actor step (the recipe before both changes), eager,
    on networks of their own and the same prioritised batches (unequal priorities, so unequal
    importance weights): the same losses, parameters, targets and priorities. (With an untrained critic
    the weights barely move the actor loss here; test_td3_modules checks the weighted actor loss.)"""
    from types import SimpleNamespace

    from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer
    from torchrl.objectives import SoftUpdate, TD3Loss
    from torchrl.trainers.algorithms.td3 import TD3OptimizationStepper

    from gnnpolicy.training.td3 import TD3Stepper

    ours, other = ggnn_run(tmp_path, False), ggnn_run(tmp_path, False)
    reference = TD3Loss(other.actor, other.qvalue, action_spec=other.env.action_spec_unbatched, num_qvalue_nets=2,
                        loss_function="l2", policy_noise=0.0, noise_clip=ours.loss.noise_clip)
    reference.make_value_estimator(gamma=float(ours.loss.value_estimator.gamma))
    reference.load_state_dict(ours.loss.state_dict())
    shared = {id(p) for p in ours.loss.parameters()} & {id(p) for p in reference.parameters()}
    assert not shared, "the two losses must not share parameters for the comparison to mean anything"
    reference_updater = SoftUpdate(reference, eps=ours.target_updater.eps)

    def sgd(params):  # not Adam: it turns rounding-level differences of near-zero gradients into +-lr
        return torch.optim.SGD(list(params), lr=0.05)

    reference_stepper = TD3OptimizationStepper(sgd(reference.actor_network_params.values(True, True)),
                                               sgd(reference.qvalue_network_params.values(True, True)),
                                               policy_update_delay=2)
    ours_stepper = TD3Stepper(sgd(ours.loss.actor_network_params.values(True, True)),
                              sgd(ours.loss.qvalue_network_params.values(True, True)), ours.target_updater,
                              policy_update_delay=2)
    with torch.no_grad():
        data = ours.env.rollout(32, ours.actor, break_when_any_done=False).reshape(-1)
    buffers, start_priorities = [], torch.rand(64) + 0.1
    for _ in range(2):
        buffer = TensorDictPrioritizedReplayBuffer(alpha=0.6, beta=0.4, storage=LazyTensorStorage(64), batch_size=16)
        buffer.extend(data.clone())
        buffer.update_priority(torch.arange(64), start_priorities)
        buffers.append(buffer)
    torch.manual_seed(1)
    batches = [buffers[0].sample() for _ in range(4)]
    weights = torch.cat([batch[ours.loss.tensor_keys.priority_weight] for batch in batches])
    assert weights.std() > 0.01, "unequal importance weights"
    outs = {}
    for name, loss, stepper, buffer in (("ours", ours.loss, ours_stepper, buffers[0]),
                                        ("reference", reference, reference_stepper, buffers[1])):
        trainer = SimpleNamespace(loss_module=loss, replay_buffer=buffer, clip_norm=None, clip_grad_norm=True,
                                  compute_loss=lambda batch, method, loss=loss: getattr(loss, method)(batch))
        outs[name] = []
        for step, batch in enumerate(batches, start=1):
            outs[name].append(stepper.step(trainer, batch.clone()))
            if stepper is reference_stepper and step % 2 == 0:  # its actor stepped: the targets follow
                reference_updater.step()
    for step, (mine, theirs) in enumerate(zip(outs["ours"], outs["reference"], strict=True), start=1):
        torch.testing.assert_close(mine["loss_qvalue"], theirs["loss_qvalue"], rtol=1e-4, atol=1e-6)
        if step % 2 == 0:  # TorchRL's stepper reports 0 between actor steps
            torch.testing.assert_close(mine["loss_actor"], theirs["loss_actor"], rtol=1e-4, atol=1e-6)
    assert_same_state(ours.loss, reference, rtol=1e-4, atol=1e-6)
    priorities = [buffer.sampler._sum_tree[i] for buffer in buffers for i in range(64)]
    assert priorities[:64] == pytest.approx(priorities[64:], rel=1e-5)
    assert priorities[:64] != pytest.approx((start_priorities ** 0.6).tolist(), rel=1e-3), "the TD errors moved them"

    bare = TD3Stepper(sgd([torch.nn.Parameter(torch.zeros(1))]), sgd([torch.nn.Parameter(torch.zeros(1))]),
                      ours.target_updater)
    with pytest.raises(ValueError, match="clip_norm=1.0 is not applied by TD3Stepper"):
        bare.step(SimpleNamespace(loss_module=ours.loss, clip_norm=1.0), batches[0])
    for run in (ours, other):
        run.env.close()
        run.eval_env.close()


def test_time_limit_targets_bootstrap_and_falls_do_not(tmp_path):
    """A hand-built batch through the recipe's own TD3Loss: two transitions alike but for how
    they ended. At a truncated step (time limit) the target is r + gamma * Q'(s', a'); at a
    terminated one (a fall) it is r."""
    r = recipe()
    cfg = r.config(tiny(tmp_path))
    run = r.build(cfg, torch.device("cpu"))
    td = run.env.reset()  # two robots
    td["action"] = torch.zeros(2, 16)
    step = run.env.step(td.clone())
    step["next", "reward"] = torch.full((2, 1), 1.5)
    step["next", "terminated"] = torch.tensor([[False], [True]])
    step["next", "truncated"] = torch.tensor([[True], [False]])
    step["next", "done"] = torch.tensor([[True], [True]])
    _, metadata = run.loss.value_loss(step)
    target, next_value = metadata["target_value"], metadata["next_state_value"]
    gamma = cfg.td3.gamma
    assert target[1].item() == pytest.approx(1.5)
    assert target[0].item() == pytest.approx(1.5 + gamma * next_value[0].item(), rel=1e-5)
    assert abs(next_value[0].item()) > 1e-6, "the test needs a non-zero next value to tell the two apart"

    # The replay buffer keeps the flags as they came (TorchRL's ReplayBufferTrainer.extend would
    # mark every step truncated).
    from gnnpolicy.training.hooks import ReplayFill

    batch = run.env.rollout(6, run.actor, break_when_any_done=False)  # [2 robots, 6 steps]
    batch["next", "truncated"][0, 2] = True
    flags = batch["next", "truncated"].clone()
    ReplayFill(run.buffer)(batch)
    stored = run.buffer.storage[:12]
    assert torch.equal(stored["next", "truncated"], flags.reshape(12, 1))
    assert torch.equal(batch["next", "truncated"], flags), "the collector's batch is left as it was"


def test_a_crafted_checkpoint_is_refused_and_nothing_runs(tmp_path, capfd):
    class Payload:
        def __reduce__(self):
            return (print, ("this ran",))

    with open(tmp_path / "checkpoint.pt", "wb") as f:
        pickle.dump({"agent": Payload()}, f)
    with pytest.raises(ValueError, match="must not run code"):
        recipe().main([f"resume={tmp_path}"])
    assert "this ran" not in capfd.readouterr().out


def test_a_ppo_run_is_not_resumed_by_the_td3_recipe(tmp_path):
    ppo = import_recipe(ROOT / "recipes" / "ppo_centipede.py")
    ppo.main(["collector.total_frames=128", "collector.frames_per_batch=128", "env.num_envs=2",
              "optim.minibatch_size=64", "optim.epochs=1", "eval.interval=128", "env.eval_envs=1",
              "eval.max_steps=5", "eval.final_episodes=1", "optim.compile=false", f"logger.dir={tmp_path}"])
    with pytest.raises(ValueError, match="is a PPO run; this recipe trains TD3 and resumes TD3 runs only"):
        recipe().main([f"resume={tmp_path}", "collector.total_frames=256"])
    with pytest.raises(ValueError, match=r"holds a policy \(best.pt\), not a training state"):
        recipe().main([f"resume={tmp_path / 'best.pt'}", "collector.total_frames=256"])


@pytest.mark.parametrize("override,message", [
    ("td3.output_stage=sigmoid", "td3.output_stage='sigmoid'; allowed: tanh, linear"),
    ("td3.activation=gelu", "td3.activation='gelu'; allowed"),
    ("optim.updates_per_frame=0.001", "gives no update per batch"),
    ("collector.init_random_frames=16", "must be at least buffer.batch_size"),
    ("model=cnn", "model='cnn'; allowed: ggnn, mlp"),
    ("buffer.size=128", r"must hold collector.init_random_frames \(256\)"),
    ("optim.actor_lr=0", "optim.actor_lr=0.0: must be positive"),
])
def test_bad_overrides_are_clear(tmp_path, override, message):
    with pytest.raises(ValueError, match=message):
        recipe().main(tiny(tmp_path / "run", 512, override))
    assert not (tmp_path / "run").exists()


def test_help_lists_every_key_and_exits_0():
    out = subprocess.run([sys.executable, str(RECIPE), "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    for key in ("td3.output_stage=", "optim.updates_per_frame=", "buffer.prioritized=", "collector.init_random_frames="):
        assert key in out.stdout
    lines = [line for line in out.stdout.splitlines() if "=" in line and line.startswith("  ")]
    assert all(len(line.split(None, 1)) == 2 for line in lines), "every key has a doc line"


def test_sigterm_stops_at_a_batch_boundary_with_a_checkpoint_and_the_run_resumes(tmp_path):
    import os
    import signal
    import time

    run = tmp_path / "stopped"
    args = tiny(run, 100_000, "eval.interval=1000000", "logger.checkpoint_interval=1000000")
    proc = subprocess.Popen([sys.executable, str(RECIPE), *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    deadline = time.time() + 240
    while time.time() < deadline and not (run / "logs" / "scalars" / "loss_qvalue.csv").exists():
        assert proc.poll() is None, "the recipe exited early"
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 143 and "stopped (received SIGTERM)" in out  # 128 + SIGTERM, as a shell reports it
    saved = load_checkpoint(run)["frames"]
    assert saved >= 256 and saved % 128 == 0, "the checkpoint is of the last whole batch"
    resumed = recipe().main([f"resume={run}", f"collector.total_frames={saved + 256}"])
    assert resumed["frames"] == saved + 256


def _cannot_record() -> str | None:
    """Why this machine cannot write the video (no FFmpeg for torchcodec, no EGL), or None."""
    try:
        check_video("csv")  # the recipes' own check: it encodes two frames
    except ValueError as err:
        return str(err)
    code = ("import os; os.environ.setdefault('MUJOCO_GL', 'egl'); import mujoco; "
            "m = mujoco.MjModel.from_xml_string('<mujoco/>'); mujoco.Renderer(m, 8, 8).close()")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    return None if out.returncode == 0 else f"no off-screen rendering (MUJOCO_GL=egl): {out.stderr[-300:]}"


CANNOT_RECORD = _cannot_record()


@pytest.mark.skipif(CANNOT_RECORD is not None, reason=str(CANNOT_RECORD))
def test_eval_video_writes_an_mp4_of_one_deterministic_episode(tmp_path):
    from torchcodec.decoders import VideoDecoder

    summary = recipe().main(tiny(tmp_path, 256, "eval.video=true", "eval.max_steps=12"))
    video = Path(summary["video"])
    assert video == tmp_path / "logs" / "videos" / "eval_video_256.mp4"
    decoder = VideoDecoder(str(video))
    frames = decoder.metadata.num_frames
    assert 2 <= frames <= 13, "the reset frame and one per step, at most eval.max_steps"
    first, last = decoder[0], decoder[frames - 1]
    assert first.shape == (3, 240, 320) and first.float().std() > 5, "a rendered scene, not a blank frame"
    assert (first.float() - last.float()).abs().mean() > 0.5, "the robot moved"


def test_a_ggnn_run_killed_between_checkpoints_resumes_with_prioritised_replay(tmp_path, killed_after_checkpoint):
    r = recipe()
    # Compiled, as the recipe's GGNN default: the one end-to-end run of the compiled steps with prioritised replay.
    args = tiny(tmp_path, 768, "model=ggnn", "ggnn.hidden_size=16", "ggnn.num_steps=1", "ggnn.critic_steps=1",
                "buffer.prioritized=true", "eval.interval=1000000", "optim.compile=true")

    with killed_after_checkpoint(512):
        r.main(args)
    weights = load_checkpoint(tmp_path)["actor"]
    summary = r.main([f"resume={tmp_path}"])
    assert summary["frames"] == 768
    # 8 updates after 256, 384, 512 before the kill; after it, 640 refills 128 of 256, 768 updates.
    assert summary["updates"] == 32
    steps = [f for f, _ in scalars(tmp_path, "loss_qvalue")]
    assert steps == [256, 384, 512, 768]
    assert not all(torch.equal(weights[k], v) for k, v in load_checkpoint(tmp_path)["actor"].items()
                   if isinstance(v, torch.Tensor)), "the resumed run trained the actor"


def test_a_td3_loss_that_goes_non_finite_stops_the_run_before_its_checkpoint(tmp_path, monkeypatch):
    """The guard after each batch's updates: NaN losses from the third batch on stop the run there,
    naming the entry and the frames; the checkpoint is the second batch's."""
    from gnnpolicy.training import td3
    from gnnpolicy.training.guard import NonFiniteError

    update, calls = td3.TD3Stepper.update, []

    def poisoned(self, *args, **kwargs):
        out = update(self, *args, **kwargs)
        calls.append(1)
        return out.apply(lambda value: value * float("nan")) if len(calls) > 8 else out  # 8 updates a batch

    monkeypatch.setattr(td3.TD3Stepper, "update", poisoned)
    with pytest.raises(NonFiniteError, match=r"is nan at 384 frames"):
        recipe().main(tiny(tmp_path))
    assert load_checkpoint(tmp_path)["frames"] == 256 and not (tmp_path / "summary.json").exists()
