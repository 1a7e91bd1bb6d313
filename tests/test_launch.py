"""A recipe run as a child process (``gnnpolicy.training.launch``): its checks, its stop on a
signal passed on by the parent, a failure reported, and ``--check``."""

import signal
import subprocess
from concurrent.futures import ThreadPoolExecutor
import sys
import time
from pathlib import Path

import pytest

from gnnpolicy.training.launch import RecipeFailed, check_recipe, keep_or_resume, run_recipe

ROOT = Path(__file__).resolve().parents[1]
PPO = ROOT / "recipes" / "ppo_centipede.py"
TINY = ["env.legs=4", "collector.frames_per_batch=128", "env.num_envs=2", "optim.minibatch_size=64", "optim.epochs=1",
        "env.eval_envs=1", "eval.max_steps=10", "eval.final_episodes=1", "optim.compile=false"]


def test_check_runs_every_check_and_writes_nothing(tmp_path):
    # four independent child processes, side by side (each spends most of its time importing torch)
    with ThreadPoolExecutor() as pool:
        command = pool.submit(subprocess.run, [sys.executable, str(PPO), *TINY, f"logger.dir={tmp_path / 'run'}", "--check"],
                              capture_output=True, text=True)
        accepted = pool.submit(check_recipe, PPO, [*TINY, f"logger.dir={tmp_path / 'run'}"])
        refused = pool.submit(check_recipe, PPO, [*TINY, "collector.total_frames=-1", f"logger.dir={tmp_path / 'run'}"])
        unknown = pool.submit(check_recipe, PPO, ["optim.epoch=3"])
    done = command.result()
    assert done.returncode == 0, done.stderr
    assert f"# checked: would start {tmp_path / 'run'}" in done.stdout and "frames_per_batch: 128" in done.stdout
    assert accepted.result() is None  # accepted: returns
    with pytest.raises(ValueError, match=r"ppo_centipede.py refuses .*collector.total_frames=-1: must be at least one batch"):
        refused.result()
    with pytest.raises(ValueError, match="unknown override key 'optim.epoch'"):
        unknown.result()
    assert not (tmp_path / "run").exists()


def test_a_sigterm_to_the_parent_stops_the_child_after_its_checkpoint(tmp_path):
    run_dir = tmp_path / "run"
    parent = subprocess.Popen(
        [sys.executable, "-c", "import sys; from gnnpolicy.training.launch import run_recipe; "
                               "sys.exit(run_recipe(sys.argv[1], sys.argv[2:]))",
         str(PPO), *TINY, "collector.total_frames=1280000", "logger.checkpoint_interval=128000", f"logger.dir={run_dir}"])
    deadline = time.monotonic() + 120
    while not (run_dir / "logs" / "scalars" / "train").exists():  # training has begun
        assert parent.poll() is None and time.monotonic() < deadline
        time.sleep(0.2)
    parent.send_signal(signal.SIGTERM)
    assert parent.wait(timeout=120) == 143  # the child's status: stopped by SIGTERM, checkpointed
    assert (run_dir / "checkpoint.pt").exists() and not (run_dir / "summary.json").exists()


def test_a_failed_run_is_reported_and_a_finished_one_kept(tmp_path):
    failing = tmp_path / "failing.py"
    failing.write_text("import sys\nsys.exit(3)\n")
    assert run_recipe(failing, []) == 3
    with pytest.raises(RecipeFailed, match="exit status 3"):
        keep_or_resume(failing, tmp_path / "r", [])
    (tmp_path / "done").mkdir()
    (tmp_path / "done" / "summary.json").write_text('{"frames": 7}')
    assert keep_or_resume(failing, tmp_path / "done", []) == {"frames": 7}  # finished: not run again
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match=r"holds \['notes.txt'\] but no checkpoint.pt"):
        keep_or_resume(failing, tmp_path / "other", [])
    assert (tmp_path / "other" / "notes.txt").read_text() == "mine"
    (tmp_path / "early" / "logs").mkdir(parents=True)  # stopped after its first best.pt, before its first checkpoint
    (tmp_path / "early" / "best.pt").write_bytes(b"")
    with pytest.raises(RecipeFailed, match="exit status 3"):  # started again: the folder was cleared
        keep_or_resume(failing, tmp_path / "early", [])
    assert not (tmp_path / "early").exists()


def test_each_study_checks_its_command_with_check(tmp_path):
    scripts = ["transfer_study.py", "reach_study.py", "zero_shot_study.py"]
    with ThreadPoolExecutor() as pool:  # side by side: each is mostly two imports of torch (the study's, its recipe's)
        done = list(pool.map(lambda script: subprocess.run(
            [sys.executable, str(ROOT / "recipes" / script), f"dir={tmp_path / script}", "--check"],
            capture_output=True, text=True), scripts))
    for script, result in zip(scripts, done):
        assert result.returncode == 0 and "# checked: would run the study in" in result.stdout, (script, result.stderr[-2000:])
        assert not (tmp_path / script).exists()

