"""The library as a TorchRL user meets it: action bounds, mismatch errors, named access, transfer."""

import os
import pickle
import subprocess
import sys

import gymnasium as gym
import mujoco
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Composite, Unbounded
from torchrl.envs import EnvBase, ExplorationType, RewardSum, TransformedEnv, set_exploration_type
from torchrl.envs.utils import RandomPolicy

import gnnpolicy
from gnnpolicy.envs import CentipedeEnv
from gnnpolicy.robots import centipede_xml
from gnnpolicy.graph import ObservationMap, RobotGraph
from gnnpolicy.modules import make_actor_critic, make_ggnn_actor, make_mlp_actor
from gnnpolicy.training import evaluate, evaluate_episodes, load_checkpoint, return_horizon, save_checkpoint


def centipede(n=6, num_envs=2, **kwargs):
    return gnnpolicy.make_env(f"gnnpolicy/Centipede-{n}-v0", num_envs=num_envs, seed=0, **kwargs)


# ------------------------------------------------------------------------ action bounds
@pytest.mark.parametrize("build", [make_ggnn_actor, make_mlp_actor])
def test_actors_fit_humanoids_small_motor_bounds(build):
    env = gnnpolicy.make_env("Humanoid-v5", num_envs=8, seed=0)
    half_range = (env.action_spec.space.high[0] - env.action_spec.space.low[0]) / 2
    assert torch.allclose(half_range, torch.full_like(half_range, 0.4))
    actor = build(env)
    td = actor(env.reset())
    torch.testing.assert_close(td["scale"], half_range.expand_as(td["scale"]))  # std relative to the range
    # However large the network's raw output, the mean (the deterministic action) stays inside.
    head = actor.module[0].module.head
    raw = torch.full((8, env.graph.num_actions), 50.0)
    loc, _ = head(raw, torch.zeros_like(raw))
    assert env.action_spec.is_in(loc) and env.action_spec.is_in(head(-raw, torch.zeros_like(raw))[0])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert env.action_spec.is_in(actor(env.reset())["action"])


def test_tanh_normal_samples_stay_inside_the_bounds():
    env = gnnpolicy.make_env("Humanoid-v5", num_envs=8, seed=0)
    actor = make_ggnn_actor(env, distribution="tanh_normal", init_log_std=1.0)
    with torch.no_grad():
        data = env.rollout(20, actor, break_when_any_done=False)
    low, high = env.action_spec.space.low[0], env.action_spec.space.high[0]
    assert ((data["action"] >= low) & (data["action"] <= high)).all()
    assert (data["action"].abs() > 0.3).any(), "a wide distribution reaches near the bounds"
    assert torch.isfinite(data["action_log_prob"]).all()


def test_unknown_action_distribution():
    with pytest.raises(ValueError, match="unknown action distribution 'beta'; allowed"):
        make_ggnn_actor(centipede(), distribution="beta")


# ----------------------------------------------------------------------------- mismatches
def test_an_actor_on_another_robots_env_fails_at_the_first_step_naming_both():
    actor = make_ggnn_actor(centipede(6))
    with pytest.raises(ValueError, match=r"built for Centipede-6 .*motors on nodes \[5, .*this network's: \[1, "):
        actor(gnnpolicy.make_env("gnnpolicy/CpCentipede-6-v0", num_envs=2).reset())
    walker = make_ggnn_actor(gnnpolicy.make_env("Walker2d-v5", num_envs=2))
    with pytest.raises(ValueError, match=r"built for Walker2d .*node type ids \[0, 1, 2, 3, 4, 5, 6\]"):
        walker(gnnpolicy.make_env("HalfCheetah-v5", num_envs=2).reset())


@pytest.mark.parametrize("model", ["ggnn", "mlp"])
def test_critics_check_the_robot_too(model):
    _, critic = make_actor_critic(model, centipede(6))
    with pytest.raises(ValueError, match="built for Centipede-6"):
        critic(gnnpolicy.make_env("gnnpolicy/CpCentipede-6-v0", num_envs=2).reset())


def test_node_features_of_the_wrong_width():
    actor = make_ggnn_actor(centipede())
    with pytest.raises(ValueError, match=r"'node_obs' has shape \(2, 17, 9\).*\[\.\.\., 17 nodes, 17 features\]"):
        actor.module[0].module(torch.zeros(2, 17, 9))
    with pytest.raises(ValueError, match=r"node features of shape \(2, 17, 9\) do not fit the network"):
        gnnpolicy.nn.GGNN(centipede().graph, 17, 1)(torch.zeros(2, 17, 9))


def test_an_actor_reading_the_flat_observation_names_the_key():
    env = centipede()
    actor = make_ggnn_actor(env, in_keys=["observation"])
    with pytest.raises(ValueError, match=r"'observation' has shape \(2, 139\).*looks like the flat observation"):
        actor(env.reset())
    with pytest.raises(ValueError, match="in_keys are"):
        make_ggnn_actor(env, in_keys=["node_obs", "node_type"])


def test_another_robots_node_features_get_no_flat_observation_hint():
    """A Walker2d actor (17 observations) on Centipede-6's node features (17 per node) is told the
    shapes, not that it reads a flat observation."""
    walker = make_ggnn_actor(gnnpolicy.make_env("Walker2d-v5", num_envs=2))
    node_obs = centipede().reset()["node_obs"]
    with pytest.raises(ValueError, match=r"has shape \(2, 17, 17\)") as refused:
        walker(TensorDict({"node_obs": node_obs, "node_type": torch.zeros(2, 17, dtype=torch.long),
                           "node_actuated": torch.zeros(2, 17, dtype=torch.bool)}, batch_size=[2]))
    assert "flat observation" not in str(refused.value)


def test_builder_arguments_fail_clearly():
    env = centipede()
    with pytest.raises(TypeError, match="unexpected keyword argument 'readout'"):
        make_ggnn_actor(env, readout="mean")
    with pytest.raises(TypeError, match="takes an env made by gnnpolicy.make_env"):
        make_ggnn_actor(env.graph)


def test_observation_map_of_another_robots_model():
    model6 = mujoco.MjModel.from_xml_string(centipede_xml(6))
    model8 = mujoco.MjModel.from_xml_string(centipede_xml(8))
    with pytest.raises(ValueError, match="is not the graph of this model .*23 joints, the model has 17"):
        ObservationMap.from_layout(model6, RobotGraph.from_mujoco(model8), CentipedeEnv.OBSERVATION_LAYOUT)
    walker = gym.make("Walker2d-v5").unwrapped.model
    cheetah = gym.make("HalfCheetah-v5").unwrapped.model
    with pytest.raises(ValueError, match="node 1 is 'thigh_joint' but the model's joint 3 is 'bthigh'"):
        ObservationMap.from_layout(cheetah, RobotGraph.from_mujoco(walker), gnnpolicy.graph.GYMNASIUM_LAYOUTS["HalfCheetah"])


def test_make_env_arguments():
    with pytest.raises(ValueError, match=r"registered with \{'num_legs': 6\}.*num_legs=8 \(the id has num_legs=6\)"):
        gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_legs=8)
    with pytest.raises(TypeError, match="seed must be an int or None, got '0'"):
        gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", seed="0")
    with pytest.raises(ValueError, match=r"disabled_legs is a collection of leg indices such as \(0, 1\), got 2"):
        gnnpolicy.make_env("gnnpolicy/Centipede-v0", num_legs=6, disabled_legs=2)
    with pytest.raises(ValueError, match="num_legs must be an integer >= 4, got 3"):
        gym.make("gnnpolicy/Centipede-3-v0")
    assert gym.make("gnnpolicy/Centipede-16-v0").unwrapped.num_legs == 16
    assert gym.make("gnnpolicy/CpCentipede-4-v0").unwrapped.disabled_legs == (0, 1)


# ---------------------------------------------------------------------------- named access
def test_the_env_names_its_parts():
    env = centipede(normalize="node_type")
    assert isinstance(env.normalizer, gnnpolicy.GraphObservationNorm) and env.normalizer.mode == "node_type"
    assert isinstance(env.graph_observation, gnnpolicy.GraphObservation)
    assert env.env_id == "gnnpolicy/Centipede-6-v0" and env.graph.name == "Centipede-6"
    plain = centipede(normalize=None)
    assert plain.normalizer is None and isinstance(plain.graph_observation, gnnpolicy.GraphObservation)


def test_dir_lists_no_modules_of_the_standard_library():
    names = dir(gnnpolicy)
    assert "os" not in names and "importlib" not in names
    assert {"make_env", "make_ggnn_actor", "transfer_policy", "load_run"} <= set(names)


def openmp_as_torch_saw_it(code: str, **env) -> tuple[str, str]:
    """Runs ``code`` in a fresh interpreter with libgomp's OMP_DISPLAY_ENV, the OpenMP variables
    replaced by ``env``: what libgomp read when torch loaded (stderr) and what ``code`` printed."""
    clean = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env=clean | {"OMP_DISPLAY_ENV": "VERBOSE"} | env)
    assert out.returncode == 0, out.stderr[-2000:]
    if "OPENMP DISPLAY ENVIRONMENT" not in out.stderr:
        pytest.skip("torch's OpenMP here is not GNU libgomp (no OMP_DISPLAY_ENV report)")
    read = [line.strip() for line in out.stderr.splitlines() if "WAIT_POLICY" in line or "SPINCOUNT" in line]
    return " ".join(read), out.stdout.strip()


# called again once torch has loaded, as a recipe's own call does when a benchmark imports it
SET_FIRST = ("from gnnpolicy.process import process_settings, set_process_defaults; set_process_defaults(); "
             "import torch; set_process_defaults(); print(process_settings())")


def test_the_process_defaults_set_before_torch_give_a_short_openmp_spin_that_torch_reads():
    read, said = openmp_as_torch_saw_it(SET_FIRST)
    assert "GOMP_SPINCOUNT = '100000'" in read  # libgomp prints PASSIVE for an unset policy too: the count tells
    assert said.startswith("OMP_WAIT_POLICY=PASSIVE GOMP_SPINCOUNT=100000") and "loaded before" not in said


SET_BY_DEFAULTS = ("from gnnpolicy.process import set_process_defaults; import os; set_process_defaults(); import torch; "
                   "print(os.environ.get('OMP_WAIT_POLICY'), os.environ.get('GOMP_SPINCOUNT'))")


def test_the_users_openmp_settings_stay():
    read, said = openmp_as_torch_saw_it(SET_BY_DEFAULTS, OMP_WAIT_POLICY="ACTIVE")
    assert "OMP_WAIT_POLICY = 'ACTIVE'" in read and "GOMP_SPINCOUNT = '30000000000'" in read  # spins on
    assert said == "ACTIVE None"
    read, said = openmp_as_torch_saw_it(SET_BY_DEFAULTS, OMP_WAIT_POLICY="PASSIVE")
    assert "GOMP_SPINCOUNT = '0'" in read and said == "PASSIVE None"
    read, said = openmp_as_torch_saw_it(SET_BY_DEFAULTS, GOMP_SPINCOUNT="5000")
    assert "GOMP_SPINCOUNT = '5000'" in read and said == "None 5000"


def test_the_process_defaults_after_torch_warn_and_say_so():
    code = ("import warnings, torch; from gnnpolicy.process import process_settings, set_process_defaults\n"
            "with warnings.catch_warnings(record=True) as caught:\n    warnings.simplefilter('always'); set_process_defaults()\n"
            "print(process_settings(), '|', caught[0].message)")
    read, said = openmp_as_torch_saw_it(code)
    assert "GOMP_SPINCOUNT = '100000'" not in read  # libgomp's own default: too late
    assert "OMP_WAIT_POLICY=(unset)" in said and "torch was loaded before set_process_defaults" in said
    assert "ran after torch loaded" in said


PURE_IMPORT = """
import os, sys, importlib, pkgutil
import torch, tensordict, torchrl, gymnasium, gymnasium.envs.mujoco, matplotlib, mujoco
backend = matplotlib.get_backend()  # resolving the default backend may load pyplot itself
pyplot_before = "matplotlib.pyplot" in sys.modules
environ = dict(os.environ)
torch_settings = (torch.get_num_threads(), torch.get_default_dtype(), torch.are_deterministic_algorithms_enabled(),
                  torch.get_float32_matmul_precision(), torch.is_grad_enabled())
import gnnpolicy
for module in pkgutil.walk_packages(gnnpolicy.__path__, "gnnpolicy."):
    importlib.import_module(module.name)
from gnnpolicy.training import plot_reward_curves
plot_reward_curves({"a": [(0, 1.0, 0.1), (1, 2.0, 0.2)]}, sys.argv[1])
changed = sorted(k for k in set(os.environ) | set(environ) if os.environ.get(k) != environ.get(k))
now = (torch.get_num_threads(), torch.get_default_dtype(), torch.are_deterministic_algorithms_enabled(),
       torch.get_float32_matmul_precision(), torch.is_grad_enabled())
print(changed, matplotlib.get_backend() == backend, "matplotlib.pyplot" in sys.modules and not pyplot_before, now == torch_settings)
"""


@pytest.mark.parametrize("mpl_backend", ["", "svg"])
def test_importing_every_module_and_plotting_leaves_the_process_as_it_was(tmp_path, mpl_backend):
    """Every gnnpolicy module imported (after the packages that set variables of their own) and a
    figure drawn: no environment variable, matplotlib backend, pyplot state or torch setting changed."""
    env = {k: v for k, v in os.environ.items() if k not in ("MPLBACKEND", "MUJOCO_GL", "OMP_WAIT_POLICY", "GOMP_SPINCOUNT",
                                                            "LP_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", PURE_IMPORT, str(tmp_path / "curve.png")], capture_output=True, text=True,
                         timeout=300, env=env | ({"MPLBACKEND": mpl_backend} if mpl_backend else {}))
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1] == "[] True False True"
    assert (tmp_path / "curve.png").stat().st_size > 1000


def test_importing_gnnpolicy_loads_neither_torch_nor_mujoco():
    """So a script may still choose MUJOCO_GL and the OpenMP settings after ``import gnnpolicy``."""
    code = "import sys, gnnpolicy, gnnpolicy.envs, gnnpolicy.robots, gnnpolicy.process; print('torch' in sys.modules, 'mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["False", "False"]


# ------------------------------------------------------------------------------- transfer
def test_transfer_policy_moves_weights_and_statistics():
    env6 = centipede(6, normalize="element")
    actor6 = make_ggnn_actor(env6)
    with torch.no_grad():
        env6.rollout(5, actor6)
    env8 = centipede(8, normalize="element")
    actor8 = gnnpolicy.transfer_policy(actor6, env8, normalizer=env6.normalizer)
    for key, value in actor6.state_dict().items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(actor8.state_dict()[key], value)
    assert env8.normalizer.frozen
    # ankle_7 is new on the 8-legged robot: it takes the average of the source's ankles.
    ankles = [i for i, t in enumerate(env6.graph.node_type_names) if t == "ankle"]
    row = env8.graph.node_names.index("ankle_7")
    torch.testing.assert_close(env8.normalizer.mean[row], env6.normalizer.mean[ankles].mean(0))
    assert actor8(env8.reset())["action"].shape == (2, 22)


def test_an_mlp_policy_does_not_move_to_another_robot():
    env6 = centipede(6)
    actor = make_mlp_actor(env6)
    with pytest.raises(ValueError, match="an mlp actor is tied to the robot it was built for, Centipede-6"):
        gnnpolicy.transfer_policy(actor, centipede(8), normalizer=env6.normalizer)
    same = gnnpolicy.transfer_policy(actor, centipede(6), normalizer=env6.normalizer)
    assert same(centipede(6).reset())["action"].shape == (2, 16)


def test_transfer_to_a_normalising_env_needs_the_statistics():
    actor = make_ggnn_actor(centipede(6))
    with pytest.raises(ValueError, match="no statistics came with the policy: pass the source env's normalizer"):
        gnnpolicy.transfer_policy(actor, centipede(8))
    assert gnnpolicy.transfer_policy(actor, centipede(8, normalize=None)) is not None


def test_weights_of_a_reordered_type_vocabulary_do_not_load():
    env = centipede()
    actor = make_ggnn_actor(env)
    vocabulary = CentipedeEnv.NODE_TYPE_VOCABULARY
    shuffled = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2,
                                  graph_kwargs={"type_vocabulary": vocabulary[::-1]})
    other = make_ggnn_actor(shuffled)
    with pytest.raises(ValueError, match=r"trained with node types \['root', 'lefthip'.*this network's graph has \['bodyupdown'"):
        other.load_state_dict(actor.state_dict())


# ---------------------------------------------------------------------------- node types
def test_left_and_right_limbs_share_node_types():
    walker = gnnpolicy.make_graph("Walker2d-v5")
    assert walker.node_type_names == ("root", "thigh", "leg", "foot", "thigh", "leg", "foot")
    humanoid = gnnpolicy.make_graph("Humanoid-v5")
    types = dict(zip(humanoid.node_names, humanoid.node_type_names))
    assert types["left_knee"] == types["right_knee"] == "knee"
    assert types["left_shoulder1"] == "shoulder1" != types["left_shoulder2"]
    ant = gnnpolicy.make_graph("Ant-v5")
    assert set(ant.node_type_names) == {"root", "hip", "ankle"}
    # The rule can still be overridden.
    own = gnnpolicy.make_graph("Walker2d-v5", node_types=lambda name: "joint" if name != "root" else "root")
    assert set(own.node_type_names) == {"root", "joint"}


def test_one_walker_policy_drives_both_legs_with_one_set_of_weights():
    env = gnnpolicy.make_env("Walker2d-v5", num_envs=2)
    net = make_ggnn_actor(env).module[0].module
    assert net.log_std.shape == (4,)  # root, thigh, leg, foot


# -------------------------------------------------------------- normaliser, devices, evaluate
def test_normaliser_statistics_stay_on_the_cpu_when_the_transform_moves():
    env = centipede(normalize="element")
    env.rollout(3)
    norm = env.normalizer
    count = norm.count.clone()
    norm.to("meta")  # what TorchRL does with make_env(device="cuda"); meta needs no GPU
    assert norm.count.device.type == "cpu" and torch.equal(norm.count, count)
    assert norm.mask.device.type == "meta"
    norm.update(torch.ones(2, 17, 17))  # numpy arithmetic still works
    assert torch.equal(norm.count, count + 2)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_make_env_on_cuda_with_normalisation():
    env = centipede(normalize="element", device="cuda")
    actor = make_ggnn_actor(env).to("cuda")
    with torch.no_grad():
        data = env.rollout(5, actor)
    assert data["next", "node_obs"].device.type == "cuda"
    assert env.normalizer.count.device.type == "cpu" and env.normalizer.count.sum() > 0


def test_evaluate_arguments_and_a_policy_without_parameters():
    env = centipede()
    with pytest.raises(ValueError, match="max_steps must be a positive int, got 0"):
        evaluate(env, RandomPolicy(env.action_spec), max_steps=0)
    assert evaluate(env, RandomPolicy(env.action_spec), max_steps=3, device="cpu").shape == (2,)


class _Countdown(EnvBase):
    """Three envs whose reward is the episode's number (1, 2, ...) per step: env 0 terminates at
    each episode's 3rd step; env 1 is truncated at its first episode's 5th step (a time limit) and
    terminates at its second's 2nd; env 2 runs on."""

    def __init__(self):
        super().__init__(batch_size=[3])
        self.observation_spec = Composite(t=Unbounded((3, 1)), shape=(3,))
        self.action_spec = Unbounded((3, 1))
        self.reward_spec = Unbounded((3, 1))

    def _reset(self, td):
        first = td is None or "_reset" not in td.keys()
        reset = torch.ones(3, 1, dtype=torch.bool) if first else td.get("_reset")
        self.t = torch.where(reset, 0.0, self.t) if not first else torch.zeros(3, 1)
        self.episode = torch.where(reset, self.episode + 1, self.episode) if not first else torch.zeros(3, 1)
        return TensorDict({"t": self.t.clone()}, batch_size=[3])

    def _step(self, td):
        self.t += 1
        t, episode = self.t[:, 0], self.episode[:, 0]
        terminated = torch.stack([t[0] >= 3, (episode[1] >= 1) & (t[1] >= 2), torch.tensor(False)]).unsqueeze(-1)
        truncated = torch.stack([torch.tensor(False), (episode[1] == 0) & (t[1] >= 5), torch.tensor(False)]).unsqueeze(-1)
        return TensorDict({"t": self.t.clone(), "reward": self.episode + 1, "terminated": terminated,
                           "truncated": truncated, "done": terminated | truncated}, batch_size=[3])

    def _set_seed(self, seed):
        return seed


def test_evaluate_episodes_counts_each_first_episode_and_how_it_ended():
    env = TransformedEnv(_Countdown(), RewardSum())
    # env 0's second episode ends at step 6 and env 1's (a termination) at step 7: neither counts
    episodes = evaluate_episodes(env, RandomPolicy(env.action_spec), max_steps=8)
    assert episodes["lengths"].tolist() == [3, 5, 8]
    assert episodes["terminated"].tolist() == [True, False, False]  # a time limit or max_steps is no fall
    assert episodes["returns"].tolist() == [3.0, 5.0, 8.0]
    assert torch.equal(evaluate(env, RandomPolicy(env.action_spec), max_steps=8), episodes["returns"])



def test_evaluate_episodes_sets_a_value_estimate_beside_the_discounted_return_that_followed():
    env = TransformedEnv(_Countdown(), RewardSum())
    value = lambda td: td.set("state_action_value", td["t"].clone())  # the steps taken before: 0, 1, 2, ...
    episodes = evaluate_episodes(env, RandomPolicy(env.action_spec), max_steps=20, value=value, gamma=0.5)
    assert return_horizon(0.5) == 7 and return_horizon(0.0) == 0
    # env 0 fell at its 3rd step (every step counts): returns to go 1.75, 1.5, 1; env 1 was cut
    # by its time limit at step 5, within the horizon of every step (none counts); env 2 ran
    # 20 steps, cut by max_steps: steps 0..13 count, each followed by 20 - t rewards of 1.
    expected = sum(2 * (1 - 0.5 ** (20 - t)) for t in range(14)) / 14
    torch.testing.assert_close(episodes["discounted_return"][[0, 2]], torch.tensor([1.75 + 1.5 + 1, 14 * expected]) / torch.tensor([3, 14]))
    torch.testing.assert_close(episodes["value_estimate"][[0, 2]], torch.tensor([1.0, 6.5]))
    assert episodes["discounted_return"][1].isnan() and episodes["value_estimate"][1].isnan()
    assert episodes["action_saturation"].isnan().all()  # an unbounded action spec has no bounds to saturate
    # gamma 0: each step's own reward, every step counts
    undiscounted = evaluate_episodes(env, RandomPolicy(env.action_spec), max_steps=20, value=value, gamma=0.0)
    torch.testing.assert_close(undiscounted["discounted_return"], torch.ones(3))
    with pytest.raises(ValueError, match="gamma must be in"):
        return_horizon(1.5)
    # a non-finite value after an episode's end (in the next, uncounted episode) leaves the counted steps alone
    calls = []

    def later(td):  # env 0's first episode is its first 3 steps
        calls.append(1)
        value = td["t"].clone()
        value[0] = float("inf") if len(calls) > 3 else value[0]
        return td.set("state_action_value", value)

    episodes = evaluate_episodes(env, RandomPolicy(env.action_spec), max_steps=20, value=later, gamma=0.5)
    assert episodes["value_estimate"][0] == 1.0


def test_evaluate_episodes_measures_the_share_of_actions_at_their_bounds():
    env = centipede()
    high = env.action_spec_unbatched.space.high
    half = lambda td: td.set("action", (high * torch.where(torch.arange(high.numel()) % 2 == 0, 1.0, 0.5)).expand(*td.batch_size, -1))
    episodes = evaluate_episodes(env, half, max_steps=4)
    torch.testing.assert_close(episodes["action_saturation"], torch.full((2,), 0.5))  # every other motor at its bound
    episodes = evaluate_episodes(env, lambda td: td.set("action", torch.zeros(*td.batch_size, high.numel())), max_steps=4)
    assert episodes["action_saturation"].eq(0).all() and "value_estimate" not in episodes
    low = env.action_spec_unbatched.space.low
    episodes = evaluate_episodes(env, lambda td: td.set("action", low.expand(*td.batch_size, -1)), max_steps=4)
    assert episodes["action_saturation"].eq(1).all()  # the low bound too
    # a mixed batch: each robot's share over its own motors (its action row is padded past them)
    mixed = gnnpolicy.make_mixed_env("gnnpolicy/Centipede-v0", [{"num_legs": 4}, {"num_legs": 6}], num_envs=2, seed=0)
    top = mixed.action_spec_unbatched.space.high
    episodes = evaluate_episodes(mixed, lambda td: td.set("action", torch.where(td["action_mask"], top, 0.0)), max_steps=4)
    torch.testing.assert_close(episodes["action_saturation"], torch.ones(2))
    mixed.close()

# ---------------------------------------------------------------------------- checkpoints
class _Payload:
    def __reduce__(self):
        return (print, ("this ran",))


def test_a_state_that_would_not_load_back_is_never_written(tmp_path):
    save_checkpoint({"frames": 3}, tmp_path / "c.pt")
    before = (tmp_path / "c.pt").read_bytes()
    with pytest.raises(TypeError, match="would not load back: it holds a pathlib.PosixPath .*str for a path"):
        save_checkpoint({"frames": 4, "dir": Path("runs/x")}, tmp_path / "c.pt")
    assert (tmp_path / "c.pt").read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["c.pt"]


def test_a_checkpoint_that_would_run_code_is_refused(tmp_path):
    path = tmp_path / "evil.pt"
    with open(path, "wb") as f:
        pickle.dump({"actor": _Payload()}, f)
    with pytest.raises(ValueError, match="not loaded .*must not run code"):
        load_checkpoint(path)
    save_checkpoint({"frames": 3, "rng": gnnpolicy.training.rng_state()}, tmp_path / "ok.pt")
    assert load_checkpoint(tmp_path / "ok.pt")["frames"] == 3


def test_env_state_round_trip_continues_exactly():
    from gnnpolicy.training import env_state, load_env_state

    a, b = centipede(num_envs=3), centipede(num_envs=3)
    action = torch.linspace(-1, 1, 16).expand(3, 16)
    td = a.reset()
    for _ in range(5):
        td = a.step(td.set("action", action))["next"]
    state = env_state(a)
    load_env_state(b, state)
    out_a = a.step(td.clone().set("action", action))
    out_b = b.step(td.clone().set("action", action))
    torch.testing.assert_close(out_a["next", "node_obs"], out_b["next", "node_obs"], rtol=0, atol=0)
    torch.testing.assert_close(out_a["next", "reward"], out_b["next", "reward"], rtol=0, atol=0)


# ---------------------------------------------------------------------------- run logs
def test_a_resumed_runs_tensorboard_logs_drop_the_steps_after_its_checkpoint(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from gnnpolicy.training.logger import make_logger

    first = make_logger("tensorboard", tmp_path)
    for step in (100, 200, 300, 400):
        first.log_scalar("train/loss", float(step), step=step)
    first.experiment.flush()
    resumed = make_logger("tensorboard", tmp_path, resumed_at=200)  # killed after its checkpoint at 200
    for step in (300, 400):
        resumed.log_scalar("train/loss", -float(step), step=step)
    resumed.experiment.flush()
    events = EventAccumulator(str(tmp_path / "logs"))
    events.Reload()
    assert [(e.step, e.value) for e in events.Scalars("train/loss")] == [(100, 100.0), (200, 200.0), (300, -300.0),
                                                                         (400, -400.0)]


def test_close_logger_finishes_a_wandb_run_or_closes_a_writer(tmp_path):
    from types import SimpleNamespace

    from gnnpolicy.training.logger import close_logger, make_logger

    calls = []
    close_logger(SimpleNamespace(experiment=SimpleNamespace(finish=lambda: calls.append("finish"))))  # a W&B run
    close_logger(SimpleNamespace(experiment=SimpleNamespace(close=lambda: calls.append("close"))))  # a SummaryWriter
    assert calls == ["finish", "close"]
    csv = make_logger("csv", tmp_path)
    csv.log_scalar("zero_shot/return_mean", 1.0, step=0)
    close_logger(csv)  # nothing held open: a no-op
    assert (tmp_path / "logs" / "scalars" / "zero_shot" / "return_mean.csv").read_text().startswith("0,1.0")
