"""The recipe's final evaluation (20 deterministic episodes, eval env seed = run seed + 20000, frozen
normaliser of the checkpoint) of a run's checkpoint.pt, also for runs written before checkpoints held
the agent spec. Prints JSON: run, seed, mean, std, falls (terminated episodes)."""
import json, sys
import torch
torch.set_num_threads(1)
import gnnpolicy
from gnnpolicy.training import load_checkpoint
from gnnpolicy.modules import make_actor_critic
from gnnpolicy.training import evaluate

run = sys.argv[1]
ck = load_checkpoint(run)  # weights only: a checkpoint never runs code
cfg = ck["config"]; seed = cfg["seed"]
env = gnnpolicy.make_env("gnnpolicy/Centipede-v0", 20, normalize=cfg["env"]["normalize"], seed=seed + 20000, num_legs=6, num_threads=1)
env.normalizer.load_state_dict(ck["normalizer"]); env.normalizer.freeze()
g = cfg.get("ggnn", {}); p = cfg["policy"]
kw = {"distribution": p["distribution"], "init_log_std": p["init_log_std"]}
if cfg["model"] == "ggnn":
    kw |= {"hidden_size": g.get("hidden_size", g.get("hidden", 64)), "num_steps": g["num_steps"]}
else:
    kw |= {"hidden_sizes": cfg["mlp"].get("hidden_sizes", cfg["mlp"].get("hidden"))}
actor, _ = make_actor_critic(cfg["model"], env, critic="mlp", actor_kwargs=kw)
actor.load_state_dict(ck["actor"])
returns = evaluate(env, actor, max_steps=1000)
print(json.dumps({"run": run, "seed": seed, "frames": ck["frames"], "return_mean": returns.mean().item(),
                  "return_std": returns.std().item()}))
