"""Fault injection, as a user meets each fault: the recipe's command in a subprocess, then its exit
status, its message, and that nothing was written or harmed (docs/faults.md lists the cases)."""

import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict

import gnnpolicy
from gnnpolicy.training import import_recipe, load_checkpoint, load_policy, load_run
from gnnpolicy.training.checkpoint import DamagedCheckpoint, save_checkpoint
from gnnpolicy.training.guard import NonFiniteError
from gnnpolicy.training.hooks import Checkpointer
from gnnpolicy.training.run import CollectorFailed, TrainingLoop, dead_workers
from conftest import last_wins

ROOT = Path(__file__).resolve().parents[1]
PPO = ROOT / "recipes" / "ppo_centipede.py"
TD3 = ROOT / "recipes" / "td3_centipede.py"
TRANSFER = ROOT / "recipes" / "transfer_centipede.py"
REACH = ROOT / "recipes" / "ppo_reach.py"
TRANSFER_STUDY, REACH_STUDY = ROOT / "recipes" / "transfer_study.py", ROOT / "recipes" / "reach_study.py"
PPO_TINY = ["env.legs=4", "collector.frames_per_batch=128", "env.num_envs=2", "optim.minibatch_size=64", "optim.epochs=1",
            "eval.interval=128", "env.eval_envs=2", "eval.max_steps=20", "eval.final_episodes=2",
            "logger.checkpoint_interval=128", "optim.compile=false"]
TD3_TINY = ["env.legs=4", "collector.frames_per_batch=128", "collector.init_random_frames=128", "env.num_envs=2",
            "buffer.batch_size=32", "optim.updates_per_frame=0.0625", "eval.interval=256", "env.eval_envs=1",
            "eval.max_steps=10", "eval.final_episodes=1", "logger.checkpoint_interval=128", "model=mlp",
            "mlp.hidden_sizes=[16,16]", "optim.compile=false", "collector.total_frames=256"]


def command(script, *args, timeout=300):
    """The recipe's command as a user runs it: exit status and everything it printed."""
    return commands((script, *args), timeout=timeout)[0]


def commands(*invocations, timeout=300):
    """Several independent commands (each ``(script, *args)``) at once, as :func:`command` runs
    one: each one's exit status and everything it printed, in order. Running them side by side
    spares the suite most of their start-up (importing torch) on a machine of several cores."""
    procs = [subprocess.Popen([sys.executable, str(script), *map(str, args)], cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for script, *args in invocations]
    done = []
    try:
        for proc in procs:
            out, err = proc.communicate(timeout=timeout)
            done.append((proc.returncode, out + err))
    finally:  # one that timed out leaves none of the others running
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return done


def tree(folder: Path) -> dict:
    """Every file under ``folder`` with its bytes and modification time: what a fault must not touch."""
    return {str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(folder.rglob("*"))
            if p.is_file()}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A finished tiny PPO run (Centipede-4) and a finished tiny TD3 run, made in this process."""
    root = tmp_path_factory.mktemp("runs")
    import_recipe(PPO).main([*PPO_TINY, "collector.total_frames=256", f"logger.dir={root / 'ppo'}"])
    import_recipe(TD3).main([*TD3_TINY, f"logger.dir={root / 'td3'}"])
    return root


def damaged_copy(run: Path, where: Path, how: str) -> Path:
    """A copy of ``run``'s folder whose checkpoint.pt has 2,000 bytes changed in its middle, or is cut to half."""
    where.mkdir()
    for path in run.rglob("*"):
        if path.is_file():
            target = where / path.relative_to(run)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(path.read_bytes())
    data = bytearray((where / "checkpoint.pt").read_bytes())
    middle = len(data) // 2
    if how == "changed":
        data[middle:middle + 2000] = bytes((b + 1) % 256 for b in data[middle:middle + 2000])
    else:
        data = data[:middle]
    (where / "checkpoint.pt").write_bytes(bytes(data))
    return where


@pytest.mark.parametrize("how, message", [
    ("changed", "is damaged: its bytes do not match the checksum written with it"),
    ("cut", "cannot be read as a torch checkpoint \\(cut short, or not one\\)"),
])
def test_a_damaged_checkpoint_is_refused_everywhere_and_nothing_is_written(runs, tmp_path, how, message):
    run = damaged_copy(runs / "ppo", tmp_path / "damaged", how)
    before = tree(run)
    resume = (PPO, f"resume={run}", "collector.total_frames=512")
    init = (PPO, *last_wins(*PPO_TINY, "env.legs=6"), f"init={run}", f"logger.dir={tmp_path / 'init'}")
    transfer = (TRANSFER, f"checkpoint={run}", "finetune.frames=0", f"logger.dir={tmp_path / 'zs'}")
    if how == "changed":  # as commands: each prints its one line
        for status, out in commands(resume, init, transfer):
            assert status == 1 and f"{run / 'checkpoint.pt'}" in out and "DamagedCheckpoint" in out
            assert re.search(message, out) and "Traceback" not in out  # refused before anything was written
    else:  # through the recipes' own start, as the commands run it
        for script, *args in (resume, init, transfer):
            recipe = import_recipe(script)
            with pytest.raises(DamagedCheckpoint, match=message):
                recipe.start(args) if hasattr(recipe, "start") else recipe.main(args)
    assert not (tmp_path / "init").exists() and not (tmp_path / "zs").exists()
    with pytest.raises(DamagedCheckpoint, match=message):
        load_run(run)
    assert tree(run) == before


def test_a_checkpoint_with_a_nan_weight_stops_the_resumed_run_and_keeps_the_files(runs, tmp_path):
    run = damaged_copy(runs / "ppo", tmp_path / "nan", "changed")
    checkpoint = load_checkpoint(runs / "ppo")
    name = next(k for k, v in checkpoint["actor"].items() if torch.is_floating_point(v) and v.numel() > 1)
    checkpoint["actor"][name].view(-1)[0] = float("nan")
    checkpoint["frames"] = 128  # the logs hold rows after it, which a resume would drop
    save_checkpoint(checkpoint, run / "checkpoint.pt")  # a NaN that training made: its checksum holds
    before = tree(run)  # refused before anything loads or is checked against it: nothing is written, logs included
    init = [*last_wins(*PPO_TINY, "env.legs=6"), f"init={run}", f"logger.dir={tmp_path / 'init'}"]
    done = commands((PPO, f"resume={run}", "collector.total_frames=384"), (PPO, *init),
                    (TRANSFER, f"checkpoint={run}", "finetune.frames=0", f"logger.dir={tmp_path / 'zs'}"))
    status, out = done[0]
    assert status == 1 and "NonFiniteError: the checkpoint's actor." in out and "cannot go on from it" in out
    with pytest.raises(NonFiniteError, match="the checkpoint's actor."):  # --check too (what the command runs first)
        import_recipe(PPO).start([f"resume={run}", "collector.total_frames=384", "--check"])
    # as the source of fine-tuning (run and --check), of a transfer, or of the API's loaders: refused
    # before anything runs or is written
    refused = f"NonFiniteError: {run / 'checkpoint.pt'}: its actor.{name} has non-finite entries"
    for status, out in done[1:]:
        assert status == 1 and refused in out
    with pytest.raises(NonFiniteError, match=re.escape(refused.split(": ", 1)[1])):
        import_recipe(PPO).start([*init, "--check"])
    assert not (tmp_path / "init").exists() and not (tmp_path / "zs").exists()
    with pytest.raises(NonFiniteError, match=re.escape(refused.split(": ", 1)[1])):
        load_run(run)
    env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0")
    with pytest.raises(NonFiniteError, match="has non-finite entries"):
        load_policy(run, env)
    env.close()
    assert tree(run) == before


BAD_INPUT = [
    (PPO, ["collector.total_frames=-2048"], "collector.total_frames=-2048: must be at least one batch"),
    (PPO, ["env.num_envs=0"], "env.num_envs=0: must be at least 1"),
    (PPO, ["optim.minibatch_size=0"], "optim.minibatch_size=0: must be at least 1"),
    (PPO, ["collector.frames_per_batch=0"], "collector.frames_per_batch=0: must be at least 1"),
    (PPO, ["optim.epoch=2"], "unknown override key 'optim.epoch'; did you mean optim.epochs?"),
    (TD3, ["seed=1", "seed=2"], "seed given 2 times (seed=1 seed=2): give each key once"),
    (TD3, ["collector.total_frames=2048"], "collector.total_frames=2048 is below collector.init_random_frames (10000)"),
    (TD3, ["buffer.batch_size=0"], "buffer.batch_size=0: must be at least 1"),
    (PPO, ["eval.max_steps=0"], "eval.max_steps=0: must be at least 1"),
    (TD3, ["eval.max_steps=-5"], "eval.max_steps=-5: must be at least 1"),
    (PPO, ["optim.lr=-1"], "optim.lr=-1.0: must be positive"),
    (PPO, ["optim.target_kl=-1"], "optim.target_kl=-1.0: 0 (off) or more"),
    (TD3, ["optim.updates_per_frame=0"], "optim.updates_per_frame=0.0: must be positive"),
    (PPO, ["optim=3"], "optim is a section of keys, not a value: give optim.KEY=VALUE (its keys: optim.lr,"),
    (PPO, ["seed=abc"], "bad override value for 'seed': 'abc' is not an integer (default 0)"),
    (TD3, ["mlp.hidden_sizes=64"], "mlp.hidden_sizes is a list, written in brackets (mlp.hidden_sizes=[a,b]); got '64'"),
    (REACH, ["env.image_size=7"], "env.image_size=7: the image encoder's two 5x5 convolutions and poolings need at least 16"),
    (REACH, ["env.threads=-1"], "env.threads=-1: 0 (one per core) or more"),
    (TRANSFER_STUDY, ["extra=[env.legs=8]"], "extra=['env.legs=8'] sets env.legs, which the study sets itself for each run"),
    (REACH_STUDY, ["extra=[seed=2]"], "extra=['seed=2'] sets seed, which the study sets itself for each run"),
]


def test_bad_counts_and_keys_are_refused_before_anything_is_written(tmp_path):
    # as a user meets it, once per recipe: the command's exit status and its last line
    cases = (BAD_INPUT[0], BAD_INPUT[5])
    done = commands(*((script, *args, f"logger.dir={tmp_path / 'run'}") for script, args, _ in cases))
    for (_, _, message), (status, out) in zip(cases, done, strict=True):
        assert status == 1 and message in out.strip().splitlines()[-1] and not (tmp_path / "run").exists()
        assert out.strip().splitlines()[-1].startswith("ValueError: ") and "Traceback" not in out  # its one line
    # every case, through the recipes' own start (what the command runs first; a study's config), in one line
    for script, args, message in BAD_INPUT:
        recipe = import_recipe(script)
        with pytest.raises(ValueError, match=re.escape(message)) as refused:
            recipe.start([*args, f"logger.dir={tmp_path / 'run'}"]) if hasattr(recipe, "start") else recipe.config(
                [*args, f"dir={tmp_path / 'run'}"])
        assert "\n" not in str(refused.value) and not (tmp_path / "run").exists()


def test_a_resume_with_another_number_of_envs_is_refused_before_anything(runs):
    before = tree(runs / "ppo")
    for script, run in ((PPO, runs / "ppo"), (TD3, runs / "td3")):
        with pytest.raises(ValueError, match="env.num_envs cannot change on resume: the run steps 2 envs"):
            import_recipe(script).start([f"resume={run}", "env.num_envs=4", "collector.total_frames=100000"])
    assert tree(runs / "ppo") == before


def test_a_run_of_the_other_algorithm_is_named_as_such(runs, tmp_path):
    before = tree(runs / "td3")
    (status, out), (transfer, transfer_out) = commands(
        (PPO, f"resume={runs / 'td3'}"),
        (TRANSFER, f"checkpoint={runs / 'td3'}", "finetune.frames=2048", f"logger.dir={tmp_path / 't'}"))
    assert status == 1 and "is a TD3 run; this recipe trains PPO and resumes PPO runs only" in out
    assert transfer == 1 and "is a TD3 run and the fine-tuning is PPO's" in transfer_out and not (tmp_path / "t").exists()
    assert "Traceback" not in out + transfer_out
    assert tree(runs / "td3") == before


def test_a_dead_collector_worker_ends_the_run_with_its_checkpoint_intact_and_resume_continues(tmp_path):
    run = tmp_path / "run"
    args = last_wins(*PPO_TINY, "env.num_envs=4", "collector.frames_per_batch=256", "collector.workers=2",
                     "collector.total_frames=2560000", "eval.interval=2560000", "logger.checkpoint_interval=256",
                     f"logger.dir={run}")
    # A worker killed in the instant the learner sends it weights is seen dead only after TorchRL's
    # wait for its acknowledgement (WEIGHT_SYNC_TIMEOUT, 60 s by default): shortened here to bound the test.
    proc = subprocess.Popen([sys.executable, str(PPO), *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env={**os.environ, "WEIGHT_SYNC_TIMEOUT": "5"})
    deadline = time.monotonic() + 180
    while not (run / "checkpoint.pt").exists():
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.2)
    workers = subprocess.run(["pgrep", "-P", str(proc.pid), "-f", "multiprocessing.spawn"], capture_output=True,
                             text=True).stdout.split()
    assert len(workers) == 2
    os.kill(int(workers[1]), signal.SIGKILL)
    killed = time.monotonic()
    out, _ = proc.communicate(timeout=120)
    assert time.monotonic() - killed < 45  # ended within a bounded time
    last = out.strip().splitlines()[-1]
    assert proc.returncode == 1 and last.startswith("gnnpolicy.training.run.CollectorFailed: collecting failed after")
    assert "(a collector worker may have died)" in last and f"is intact: continue with resume={run}" in last
    frames = load_checkpoint(run)["frames"]
    assert frames >= 256
    status, out = command(PPO, f"resume={run}", f"collector.total_frames={frames + 512}")
    assert status == 0 and json.loads((run / "summary.json").read_text())["frames"] == frames + 512


def test_the_workers_are_started_with_the_stop_signals_blocked():
    from gnnpolicy.training.collectors import _started_ignoring_stop_signals

    with _started_ignoring_stop_signals():  # what a worker started here inherits through spawn's exec
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, set())
    assert {signal.SIGINT, signal.SIGTERM} <= blocked
    assert not {signal.SIGINT, signal.SIGTERM} & signal.pthread_sigmask(signal.SIG_BLOCK, set())  # the learner's own


def test_a_repeated_sigterm_is_one_stop_request_and_a_second_ctrl_c_interrupts():
    from gnnpolicy.training.run import StopRequest

    stop = StopRequest(grace_seconds=3600.0)
    stop(signal.SIGTERM, None)
    stop(signal.SIGTERM, None)  # the scheduler's, passed on by a parent recipe: the same request
    assert stop.requested and stop.signal_name == "SIGTERM"
    late = StopRequest(grace_seconds=0.0)
    late(signal.SIGTERM, None)
    with pytest.raises(KeyboardInterrupt):  # a SIGTERM after the grace: interrupt
        late(signal.SIGTERM, None)
    ctrl_c = StopRequest()
    ctrl_c(signal.SIGINT, None)
    with pytest.raises(KeyboardInterrupt):  # pressed twice: interrupt
        ctrl_c(signal.SIGINT, None)


def test_a_stop_signal_to_the_whole_group_reaches_the_workers_too_and_the_run_still_stops_with_its_checkpoint(tmp_path):
    """A scheduler's SIGTERM to every process of the job (as a Ctrl-C at a terminal signals the
    whole process group): the workers ignore it, the learner ends its batch, checkpoints and exits 143."""
    run = tmp_path / "run"
    args = last_wins(*PPO_TINY, "env.num_envs=4", "collector.frames_per_batch=256", "collector.workers=2",
                     "collector.total_frames=2560000", "eval.interval=2560000", "logger.checkpoint_interval=2560000",
                     f"logger.dir={run}")
    proc = subprocess.Popen([sys.executable, str(PPO), *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    deadline = time.monotonic() + 180
    while not (run / "logs" / "scalars" / "train" / "loss_critic.csv").exists():  # a first batch trained
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 143 and "stopped (received SIGTERM)" in out, out[-2000:]
    frames = load_checkpoint(run)["frames"]
    assert frames >= 256 and f"continue with resume={run}" in out


class _EndedWorker:
    exitcode = -9


class _CollectorWithADeadWorker:
    procs = [SimpleNamespace(exitcode=None), _EndedWorker()]

    def update_policy_weights_(self):
        raise AssertionError("weights sent to a dead worker (TorchRL would wait for its answer)")


def test_a_worker_found_dead_after_a_batch_ends_the_run_before_any_weights_are_sent(tmp_path):
    checkpointer = Checkpointer(tmp_path / "checkpoint.pt", 100, {})
    checkpointer.save()
    loop = TrainingLoop(_CollectorWithADeadWorker(), evaluation=None, checkpointer=checkpointer, logger=None,
                        frames=256, total_frames=1024)
    assert dead_workers(_CollectorWithADeadWorker()) == ["1 (exit code -9)"]
    with pytest.raises(CollectorFailed, match=r"after 256 frames .*worker process 1 \(exit code -9\) ended.*"
                                              rf"is intact: continue with resume={re.escape(str(tmp_path))}"):
        loop.end_of_batch(512)


class _ClosedWorker:
    @property
    def exitcode(self):
        raise ValueError("process object is closed")


class _CollectorThatFailsToCloseAWorker:
    """TorchRL's collector after a worker died: it stops the others and may fail to close one in time."""

    def __init__(self, procs):
        self.procs = procs

    def __iter__(self):
        yield TensorDict()
        raise ValueError("Cannot close a process while it is still running.")


@pytest.mark.parametrize("procs, error", [([_ClosedWorker(), _EndedWorker()], CollectorFailed),
                                          ([SimpleNamespace(exitcode=None)], ValueError)])
def test_a_value_error_while_collecting_is_a_collector_failure_only_when_a_worker_has_ended(tmp_path, procs, error):
    checkpointer = Checkpointer(tmp_path / "checkpoint.pt", 100, {})
    loop = TrainingLoop(_CollectorThatFailsToCloseAWorker(procs), evaluation=None, checkpointer=checkpointer,
                        logger=None, frames=0, total_frames=1024)
    with pytest.raises(error, match="worker process 1 \\(exit code -9\\) ended.*before its first checkpoint"
                       if error is CollectorFailed else "Cannot close"):
        for _ in loop.batches():
            pass


def test_a_run_sigkilled_at_random_points_resumes_each_time_to_the_result_of_a_run_never_killed(tmp_path):
    args = last_wins(*PPO_TINY, "collector.total_frames=768", "eval.interval=256", "optim.anneal_lr=false")
    # the run never killed, beside the killed one
    whole = subprocess.Popen([sys.executable, str(PPO), *args, f"logger.dir={tmp_path / 'whole'}"], cwd=ROOT,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        killed_and_resumed(tmp_path / "killed", args)
        assert whole.wait(timeout=300) == 0
    finally:
        if whole.poll() is None:
            whole.kill()
            whole.wait()
    whole, killed = (json.loads((tmp_path / name / "summary.json").read_text()) for name in ("whole", "killed"))
    assert killed["frames"] == whole["frames"] == 768
    assert killed["curve"] == whole["curve"] and killed["eval_return_mean"] == whole["eval_return_mean"]
    losses = lambda name: (tmp_path / name / "logs" / "scalars" / "train" / "loss_critic.csv").read_text()  # noqa: E731
    assert losses("killed") == losses("whole")


def killed_and_resumed(run, args):
    """The PPO command SIGKILLed at random moments after its first checkpoint and resumed each
    time, then run to its end."""
    rng, kills = random.Random(0), 0
    start = [*args, f"logger.dir={run}"]
    for _ in range(2):
        proc = subprocess.Popen([sys.executable, str(PPO), *start], cwd=ROOT, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 180
        while not (run / "checkpoint.pt").exists():  # the first checkpoint: the run has a state to go back to
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(rng.uniform(0.0, 2.0))  # then somewhere in a batch, an evaluation or a checkpoint's writing
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
        proc.wait()
        load_checkpoint(run)  # whole, whatever the moment
        if (run / "summary.json").exists():
            break
        start = [f"resume={run}"]
    assert kills >= 1
    if not (run / "summary.json").exists():
        status, _ = command(PPO, f"resume={run}")
        assert status == 0


def test_the_distributed_port_choice_checks_every_port_it_will_use(monkeypatch):
    import socket

    from gnnpolicy.training.collectors import _free_port, _port_is_free

    port = _free_port()
    assert all(_port_is_free(p) for p in (port, port + 1, port + 2))
    with socket.socket() as held:
        held.bind(("localhost", port + 1))
        assert not _port_is_free(port + 1) and _port_is_free(port)
    # a candidate whose next port, or the one after, is taken is passed over
    from gnnpolicy.training import collectors

    for taken in (1, 2):
        candidates = []

        def one_taken(p):
            if not candidates:
                candidates.append(p)
            return p != candidates[0] + taken and _port_is_free(p)

        monkeypatch.setattr(collectors, "_port_is_free", one_taken)
        assert collectors._free_port() != candidates[0]


def test_a_run_without_video_leaves_no_empty_folders(runs):
    assert sorted(p.name for p in (runs / "ppo" / "logs").iterdir()) == ["scalars"]


def test_the_gymnasium_centipede_refuses_a_non_finite_action():
    import gymnasium as gym
    import numpy as np

    env = gym.make("gnnpolicy/Centipede-4-v0")
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape)
    action[3] = np.nan
    with pytest.raises(ValueError, match=r"the action has non-finite entries at indices \[3\]"):
        env.step(action)
    env.close()


def test_a_run_killed_before_its_first_checkpoint_says_what_to_do(tmp_path):
    run = tmp_path / "run"
    (run / "logs" / "scalars").mkdir(parents=True)  # what such a run leaves
    with pytest.raises(ValueError, match="holds only the logs of a run stopped before its first checkpoint"):
        import_recipe(PPO).start([f"logger.dir={run}"])
    with pytest.raises(FileNotFoundError, match="the run stopped before its first checkpoint .*delete"):
        import_recipe(PPO).start([f"resume={run}"])



def test_a_frame_total_the_batch_does_not_divide_is_rounded_up_and_said_when_given(tmp_path, capsys):
    import_recipe(PPO).start([*PPO_TINY, "collector.total_frames=300", f"logger.dir={tmp_path / 'a'}"])
    assert "collector.total_frames=300 is not a multiple of collector.frames_per_batch=128: the run trains 384 " \
           "frames (3 batches)" in capsys.readouterr().out
    import_recipe(PPO).start([f"logger.dir={tmp_path / 'b'}"])  # the default total is not repeated back
    assert "not a multiple" not in capsys.readouterr().out


def test_a_resume_that_changes_where_the_run_ends_says_so(runs, capsys):
    import_recipe(PPO).start([f"resume={runs / 'ppo'}", "collector.total_frames=512", "optim.lr=0.0001"])
    assert "resumed at 256 frames: the run now ends at 512 frames (collector.total_frames=512; it was 256)" \
        in capsys.readouterr().out


@pytest.mark.parametrize("damage", ["cut 1", "cut 20", "cut 48", "mark changed", "bytes appended"])
def test_a_checkpoint_whose_end_was_cut_or_changed_is_refused(tmp_path, damage):
    path = save_checkpoint({"actor": {"weight": torch.ones(3)}, "frames": 7}, tmp_path / "checkpoint.pt")
    data = bytearray(path.read_bytes())
    how, _, count = damage.partition(" ")
    if how == "cut":
        data = data[:-int(count)]
    elif damage == "mark changed":
        data[-40] ^= 0xFF
    else:
        data += b"\0" * 10
    path.write_bytes(bytes(data))
    with pytest.raises(DamagedCheckpoint, match=re.escape(str(path)) + " is damaged"):
        load_checkpoint(path)


def test_a_checkpoint_without_a_checksum_loads_with_a_warning(tmp_path):
    torch.save({"frames": 7}, tmp_path / "other.pt")  # written by another program
    with pytest.warns(UserWarning, match="has no checksum"):
        assert load_checkpoint(tmp_path / "other.pt") == {"frames": 7}
    save_checkpoint({"frames": 7}, tmp_path / "ours.pt")
    assert load_checkpoint(tmp_path / "ours.pt") == {"frames": 7}  # the checksum's own entry is not handed back


def test_extending_a_finished_run_whose_rate_reached_0_is_refused_by_check_and_start(runs, capsys):
    message = "the run's learning rate reached 0 at its 256 frames; pass optim.lr=X"
    for extra in ([], ["--check"]):
        with pytest.raises(ValueError, match=re.escape(message)):
            import_recipe(PPO).start([f"resume={runs / 'ppo'}", "collector.total_frames=512", *extra])
    import_recipe(PPO).start([f"resume={runs / 'ppo'}", "collector.total_frames=512", "optim.lr=0.0001"])
