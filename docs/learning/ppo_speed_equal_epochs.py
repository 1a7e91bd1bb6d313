"""The PPO recipe before (c552154) and after the Trainer move at equal epochs (target-KL stop off,
reward scale 1), alternating, after a warm-up row that pays torch.compile's tracing.

    git show c552154:recipes/ppo_centipede.py > ppo_before.py
    python docs/learning/ppo_speed_equal_epochs.py ppo_before.py
"""
import os
import platform
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
import gnnpolicy  # noqa: E402, F401
from gnnpolicy.training import import_recipe  # noqa: E402

new = import_recipe(ROOT / "recipes" / "ppo_centipede.py")
old = import_recipe(sys.argv[1])


def row(recipe, frames, *extra):
    with tempfile.TemporaryDirectory() as d:
        s = recipe.main([f"collector.total_frames={frames}", "eval.interval=100000000", "eval.max_steps=1",
                         f"logger.dir={d}", "model=ggnn", "optim.target_kl=0", *extra])
    return s["fps"]


print("warm-up (on the Trainer)", round(row(new, 20480, "loss.reward_scale=1")), flush=True)
for name, recipe, extra in [("before", old, ()), ("on the Trainer", new, ("loss.reward_scale=1",))] * 2:
    print(name, round(row(recipe, 51200, *extra)), flush=True)
print(platform.processor(), os.cpu_count())
