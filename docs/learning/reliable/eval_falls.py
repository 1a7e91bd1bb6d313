"""20 deterministic episodes (seed 123) of a learning run's final checkpoint (runs written by the recipe of 2026-12-14, before its move onto TorchRL's Trainer)
with the code the run was trained with. Prints mean, std, falls and the front torso's x distance (JSON)."""
import sys, json
import numpy as np, torch
from torchrl.envs import ExplorationType, set_exploration_type
import gnnpolicy
from gnnpolicy.training import load_checkpoint
from gnnpolicy.modules import make_actor_critic

run = sys.argv[1]
ck = load_checkpoint(run)  # weights only: a checkpoint never runs code
cfg = ck["config"]
env = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", 20, normalize=cfg["env"]["normalize"], seed=123)
env.transform[1].load_state_dict(ck["normalizer"]); env.transform[1].freeze()
actor, _ = make_actor_critic(cfg["model"], env, critic=cfg["critic"],
    actor_kwargs={"distribution": cfg["policy"]["distribution"], "init_log_std": cfg["policy"]["init_log_std"],
                  "hidden_size": cfg["ggnn"]["hidden_size"], "num_steps": cfg["ggnn"]["num_steps"]},
    critic_kwargs={})
actor.load_state_dict(ck["actor"])
robots = env.base_env.envs
front = lambda: np.array([r.data.xipos[r._front_torso, 0] for r in robots])
with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
    td = env.reset(); x0 = front(); xf = x0.copy()
    ret = np.zeros(20); length = np.zeros(20, int); fell = np.zeros(20, bool); running = np.ones(20, bool)
    for step in range(1, 1001):
        td = env.step(actor(td)); x = front()
        xf[running] = x[running]; ret[running] = td["next", "episode_reward"].reshape(-1).numpy()[running]
        length[running] = step
        term = td["next", "terminated"].reshape(-1).numpy(); done = td["next", "done"].reshape(-1).numpy()
        fell |= running & term; running &= ~done
        if not running.any(): break
        td = td["next"]
print(json.dumps({"run": run, "return_mean": float(ret.mean()), "return_std": float(ret.std()), "falls": int(fell.sum()),
                  "mean_length": float(length.mean()), "distance_mean": float((xf - x0).mean())}))
