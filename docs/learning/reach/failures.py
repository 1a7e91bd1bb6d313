"""Where trained reaching policies fail: 100 deterministic episodes (seed 777) of a run's final
policy on the planar arm, the failed episodes' target radius and angle, and the joints' angles
at the end (for the unlimited arm, the largest |angle| reached).

    python docs/learning/reach/failures.py RUN_DIR [RUN_DIR ...]

(The runs' checkpoints are not in the repository; failures.txt is this script's output on them.)
"""

import sys

import torch
from torchrl.envs import ExplorationType, set_exploration_type

import gnnpolicy  # noqa: F401
from gnnpolicy.training import load_run

for run_dir in sys.argv[1:]:
    run = load_run(run_dir, num_envs=100, seed=777)
    env = run.env
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.reset()
        target = td["target"].clone()
        done = torch.zeros(100, dtype=torch.bool)
        success = torch.zeros(100, dtype=torch.bool)
        final_q, largest = torch.zeros(100, 2), torch.zeros(100)
        for _ in range(300):
            out, td = env.step_and_maybe_reset(run.actor(td))
            ended = out["next", "done"].squeeze(-1) & ~done
            success |= ended & out["next", "terminated"].squeeze(-1)
            q = out["next", "joints"][:, :2]
            largest = torch.where(done, largest, torch.maximum(largest, q.abs().max(-1).values))
            final_q[ended] = q[ended]
            done |= ended
    failed = ~success
    print(f"{run_dir}: {int(failed.sum())} of 100 failed")
    print("  target radius:", [round(v, 2) for v in target[failed].norm(dim=-1).tolist()])
    print("  target angle:", [round(v, 2) for v in torch.atan2(target[failed, 1], target[failed, 0]).tolist()])
    print("  joint angles at the end:", [[round(a, 2) for a in row] for row in final_q[failed].tolist()])
    print("  largest |angle|, failed:", [round(v, 1) for v in largest[failed].tolist()],
          "median of the reached:", round(largest[success].median().item(), 2))
    env.close()
