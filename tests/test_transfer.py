"""Morphology transfer: policies on other Centipedes, MLPAA, the errors, and recipes/transfer_centipede.py."""

import json
from pathlib import Path

import pytest
import torch

import gnnpolicy
from gnnpolicy.modules.weight_transfer import graph_net, load_transferred, mlpaa_transfer
from gnnpolicy.training import centipede, load_run, transfer_critic, transfer_policy
from gnnpolicy.training.zero_shot import frames_to_reach
from gnnpolicy.training import import_recipe
from gnnpolicy.training.launch import RecipeFailed, RecipeRefused
from test_td3_recipe import CANNOT_RECORD
from conftest import last_wins

ROOT = Path(__file__).resolve().parents[1]
TARGETS = [(4, False, 10), (8, False, 22), (10, False, 28), (8, True, 18)]


def robot(legs, disabled=False, num_envs=2, normalize="element"):
    env_id, kwargs, _ = centipede(legs, disabled)
    return gnnpolicy.make_env(env_id, num_envs=num_envs, normalize=normalize, seed=0, **kwargs)


def randomise(module):
    with torch.no_grad():
        for p in module.parameters():
            p.normal_(0, 0.3)
    return module


@pytest.mark.parametrize("model", ["ggnn", "mlp"])
@pytest.mark.parametrize("legs,disabled,actions", TARGETS)
def test_a_centipede_6_policy_acts_on_other_centipedes(model, legs, disabled, actions):
    env6 = robot(6)
    actor6 = randomise(gnnpolicy.make_ggnn_actor(env6, num_steps=2) if model == "ggnn" else gnnpolicy.make_mlp_actor(env6))
    with torch.no_grad():
        env6.rollout(3, actor6)
    env = robot(legs, disabled)
    moved = transfer_policy(actor6, env, normalizer=env6.normalizer, mlpaa=True)
    td = moved(env.reset())
    assert td["action"].shape == (2, actions) and td["loc"].isfinite().all()
    assert bool(env.action_spec.is_in(td["loc"]))
    critic = transfer_critic(randomise(gnnpolicy.make_mlp_critic(env6)), env, mlp="mlpaa")
    assert critic(env.reset())["state_value"].shape == (2, 1)


def _feature_names(net):
    graph, width = net.check.graph, net.check.in_features
    return [(graph.node_names[int(i) // width], int(i) % width) for i in net.flat.flat_index]


def test_mlpaa_keeps_what_both_robots_have_and_starts_the_rest_at_zero():
    env6, env8 = robot(6), robot(8, disabled=True)
    actor6 = randomise(gnnpolicy.make_mlp_actor(env6))
    actor8 = mlpaa_transfer(actor6, gnnpolicy.make_mlp_actor(env8))
    net6, net8 = graph_net(actor6), graph_net(actor8)
    first6, first8 = net6.net[0], net8.net[0]
    columns6 = {name: j for j, name in enumerate(_feature_names(net6))}
    new_columns = 0
    for j, name in enumerate(_feature_names(net8)):
        if name in columns6:
            assert torch.equal(first8.weight[:, j], first6.weight[:, columns6[name]])
        else:
            assert not first8.weight[:, j].any()
            new_columns += 1
    assert new_columns == 6 * 8  # legs 6 and 7 and body_3's two joints: 6 nodes of 8 features
    torch.testing.assert_close(first8.bias, first6.bias)
    torch.testing.assert_close(net8.net[2].weight, net6.net[2].weight)  # hidden layers copied
    motors6 = [env6.graph.node_names[i] for i in env6.graph.actuator_nodes]
    for k, i in enumerate(env8.graph.actuator_nodes.tolist()):
        name = env8.graph.node_names[i]
        last6, last8 = net6.net[-1], net8.net[-1]
        if name in motors6:
            assert torch.equal(last8.weight[k], last6.weight[motors6.index(name)])
            assert net8.log_std[k] == net6.log_std[motors6.index(name)]
        else:  # a new motor: zero weights and bias, the mean log-std
            assert not last8.weight[k].any() and last8.bias[k] == 0
            torch.testing.assert_close(net8.log_std[k], net6.log_std.mean())


def test_an_mlpaa_critic_keeps_its_value_output_and_the_shared_inputs():
    env6, env8 = robot(6, normalize=None), robot(8, normalize=None)
    critic6 = randomise(gnnpolicy.make_mlp_critic(env6))
    critic8 = transfer_critic(critic6, env8, mlp="mlpaa")
    net6, net8 = graph_net(critic6), graph_net(critic8)
    torch.testing.assert_close(net8.net[-1].weight, net6.net[-1].weight)  # the one value output
    torch.testing.assert_close(net8.net[-1].bias, net6.net[-1].bias)
    # on a target observation whose new nodes are zero and whose shared nodes are the source's,
    # the value is the source's
    names6, names8 = env6.graph.node_names, env8.graph.node_names
    obs6 = torch.randn(3, env6.graph.num_nodes, env6.obs_map.num_features) * env6.obs_map.mask
    obs8 = torch.zeros(3, env8.graph.num_nodes, env8.obs_map.num_features)
    for i, name in enumerate(names6):
        obs8[:, names8.index(name)] = obs6[:, i]
    torch.testing.assert_close(net8(obs8), net6(obs6))
    obs8[:, names8.index("ankle_7")] = 5.0  # a new node's inputs have zero weights
    torch.testing.assert_close(net8(obs8), net6(obs6))


def test_under_mlpaa_the_shared_motors_act_as_on_the_source_robot():
    """With zero weights on the new inputs, the shared motors' actions do not depend on the new
    nodes, and equal the source's on the same shared observation."""
    env6, env8 = robot(6, normalize=None), robot(8, normalize=None)
    actor6 = randomise(gnnpolicy.make_mlp_actor(env6))
    actor8 = transfer_policy(actor6, env8, mlpaa=True)
    names6, names8 = env6.graph.node_names, env8.graph.node_names
    obs6 = torch.randn(3, env6.graph.num_nodes, env6.obs_map.num_features) * env6.obs_map.mask
    obs8 = torch.randn(3, env8.graph.num_nodes, env8.obs_map.num_features) * env8.obs_map.mask
    for i, name in enumerate(names6):
        obs8[:, names8.index(name)] = obs6[:, i]
    loc6, _ = graph_net(actor6)(obs6)
    loc8, _ = graph_net(actor8)(obs8)
    motors8 = [names8[i] for i in env8.graph.actuator_nodes]
    for k, i in enumerate(env6.graph.actuator_nodes.tolist()):
        torch.testing.assert_close(loc8[:, motors8.index(names6[i])], loc6[:, k])


def test_weights_that_do_not_fit_are_refused_by_name():
    env6, env8 = robot(6), robot(8)
    narrow = gnnpolicy.make_ggnn_actor(env6, hidden_size=32)
    with pytest.raises(ValueError, match=r"do not fit the ggnn actor.*shapes differ \(.*saved \(128, 32\), here \(256, 64\)"):
        load_transferred(gnnpolicy.make_ggnn_actor(env8), narrow.state_dict(), what="the ggnn actor")
    with pytest.raises(ValueError, match="an mlp actor is tied to the robot it was built for, Centipede-6.*mlpaa=True"):
        transfer_policy(gnnpolicy.make_mlp_actor(env6), env8, normalizer=env6.normalizer)
    with pytest.raises(ValueError, match="MLPAA keeps the hidden layers: the source MLP has hidden sizes \\[64, 64\\]"):
        mlpaa_transfer(gnnpolicy.make_mlp_actor(env6), gnnpolicy.make_mlp_actor(env8, hidden_sizes=(32, 32)))
    # a robot with node types the GGNN has no weights for
    cheetah = gnnpolicy.make_env("HalfCheetah-v5", num_envs=1, normalize=None)
    with pytest.raises(ValueError, match=r"weights for the node types \['root', 'lefthip', .*has the node types "
                                         r"\['root', 'bthigh'"):
        transfer_policy(gnnpolicy.make_ggnn_actor(robot(6, normalize=None)), cheetah)


def test_a_fresh_mlp_critic_is_untrained_and_a_ggnn_critic_carries_over():
    env6, env8 = robot(6), robot(8)
    mlp6 = randomise(gnnpolicy.make_mlp_critic(env6))
    fresh = transfer_critic(mlp6, env8, mlp="fresh")
    assert graph_net(fresh).net[0].weight.abs().max() < 1  # orthogonal init, not the randomised source
    ggnn6 = randomise(gnnpolicy.make_ggnn_critic(env6, num_steps=2))
    ggnn8 = transfer_critic(ggnn6, env8)
    for key, value in ggnn6.state_dict().items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(ggnn8.state_dict()[key], value)
    with pytest.raises(ValueError, match="mlp='copy': allowed mlpaa, fresh"):
        transfer_critic(mlp6, env8, mlp="copy")


def test_frames_to_reach():
    curve = [(2048, 10.0, 1.0), (4096, 120.0, 1.0), (6144, 90.0, 1.0)]
    assert frames_to_reach(curve, 100.0) == 4096
    assert frames_to_reach(curve, 100.0, start=150.0) == 0
    assert frames_to_reach(curve, 500.0) is None


# ------------------------------------------------------------------------------- the recipes
def _ppo_tiny(run_dir, *extra):
    return last_wins("collector.total_frames=256", "collector.frames_per_batch=128", "env.num_envs=2", "optim.minibatch_size=64",
            "optim.epochs=1", "eval.interval=128", "env.eval_envs=2", "eval.max_steps=20", "eval.final_episodes=2",
            "logger.checkpoint_interval=128", "optim.compile=false", f"logger.dir={run_dir}", *extra)


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """Tiny Centipede-4 PPO runs: a GGNN, an MLP, and a GGNN without normalisation."""
    ppo = import_recipe(ROOT / "recipes" / "ppo_centipede.py")
    root = tmp_path_factory.mktemp("sources")
    runs = {"ggnn": ("env.legs=4",), "mlp": ("env.legs=4", "model=mlp"),
            "none": ("env.legs=4", "env.normalize=none")}
    for name, extra in runs.items():
        ppo.main(_ppo_tiny(root / name, *extra))
    return root


def transfer(source, run_dir, *extra):
    recipe = import_recipe(ROOT / "recipes" / "transfer_centipede.py")
    return recipe.main(last_wins(*([f"checkpoint={source}"] if source else []), "env.legs=6", "zero_shot.episodes=3", "zero_shot.max_steps=20",
                        "collector.frames_per_batch=128", "env.num_envs=2", "optim.minibatch_size=64", "optim.epochs=1",
                        "eval.interval=128", "env.eval_envs=2", "eval.max_steps=20", "eval.final_episodes=2",
                        "logger.checkpoint_interval=128", "optim.compile=false", f"logger.dir={run_dir}", *extra))


def test_transfer_recipe_zero_shot_then_finetune_then_resume(sources, tmp_path):
    run_dir = tmp_path / "t"
    summary = transfer(sources / "ggnn", run_dir, "finetune.frames=256", "finetune.target_return=-1e9",
                       "zero_shot.source=true", "optim.anneal_lr=false")  # a constant rate: the run can go on
    saved = json.loads((run_dir / "summary.json").read_text())
    assert saved["zero_shot"]["episodes"] == 3 and saved["source_zero_shot"]["episodes"] == 3
    assert saved["source_robot"] == "Centipede-4" and saved["robot"] == "Centipede-6"
    assert summary["frames"] == 256 and saved["frames_to_target"] == 0  # the zero-shot return already reached it
    episodes = json.loads((run_dir / "zero_shot.json").read_text())["zero_shot"]
    assert len(episodes["returns"]) == len(episodes["terminated"]) == 3 and "lengths" not in saved["zero_shot"]
    # zero_shot.max_steps=20: an episode that did not end by termination ran all 20 steps
    assert all(length == 20 if not fell else 1 <= length <= 20
               for length, fell in zip(episodes["lengths"], episodes["terminated"]))
    assert saved["zero_shot"]["terminated_episodes"] == sum(episodes["terminated"])
    for name, key in (("zero_shot", "zero_shot"), ("zero_shot_source", "source_zero_shot")):  # through the logger
        logged = (run_dir / "logs" / "scalars" / name / "return_mean.csv").read_text().split(",")
        assert int(logged[0]) == 0 and float(logged[1]) == pytest.approx(saved[key]["return_mean"])
    assert (run_dir / "reward_curve.png").stat().st_size > 0
    finetuned = load_run(run_dir / "finetune")
    assert finetuned.env.graph.num_actions == 16 and finetuned.frames == 256
    assert finetuned.config["optim"]["lr"] == pytest.approx(1e-4)  # the transfer recipe's rate, not PPO's 3e-4
    recipe = import_recipe(ROOT / "recipes" / "transfer_centipede.py")
    resumed = recipe.main([f"resume={run_dir}", "finetune.frames=512"])
    assert resumed["frames"] == 512 and resumed["zero_shot"] == saved["zero_shot"]
    before = (run_dir / "summary.json").read_bytes()
    with pytest.raises(ValueError, match=r"is finished \(512 fine-tuning frames\); pass finetune.frames=N with N > 512"):
        recipe.main([f"resume={run_dir}"])
    assert (run_dir / "summary.json").read_bytes() == before


def test_a_transfer_run_killed_while_fine_tuning_resumes_as_if_never_stopped(sources, tmp_path, monkeypatch,
                                                                            sigkilled_after_checkpoint):
    args = ("finetune.frames=384", "optim.anneal_lr=false")
    transfer(sources / "ggnn", tmp_path / "whole", *args)
    recipe = import_recipe(ROOT / "recipes" / "transfer_centipede.py")
    with monkeypatch.context() as patch:  # the fine-tuning's process is SIGKILLed after its checkpoint at 256
        patch.setattr(recipe, "PPO_RECIPE", sigkilled_after_checkpoint(recipe.PPO_RECIPE, 256))
        with pytest.raises(RecipeFailed, match="exit status 137"):
            transfer(sources / "ggnn", tmp_path / "killed", *args)
    assert not (tmp_path / "killed" / "summary.json").exists()
    logs = lambda run, name: run / "finetune" / "logs" / "scalars" / "train" / f"{name}.csv"  # noqa: E731
    logs(tmp_path / "killed", "loss_objective").write_text("")  # a restart from frame 0 would log 128 and 256 again
    checked = []

    def refused(script, overrides):  # the PPO recipe refusing the fine-tuning's resume
        checked.append(overrides)
        raise RecipeRefused("ppo_centipede.py refuses: optim.lr=0.0: must be positive", "optim.lr=0.0: must be positive")

    finetune = tmp_path / "killed" / "finetune"
    before = sorted(p.name for p in finetune.iterdir())
    with monkeypatch.context() as patch:
        patch.setattr(recipe, "check_recipe", refused)
        with pytest.raises(ValueError, match="^the fine-tuning: optim.lr=0.0: must be positive"):
            recipe.main([f"resume={tmp_path / 'killed'}"])
    assert checked[0][0] == f"resume={finetune}" and sorted(p.name for p in finetune.iterdir()) == before
    resumed = recipe.main([f"resume={tmp_path / 'killed'}"])  # checked by the PPO recipe, then resumed
    whole = json.loads((tmp_path / "whole" / "summary.json").read_text())
    assert resumed["frames"] == 384 and resumed["curve"] == whole["curve"]
    assert logs(tmp_path / "killed", "loss_critic").read_text() == logs(tmp_path / "whole", "loss_critic").read_text()
    rows = logs(tmp_path / "killed", "loss_objective").read_text().split()
    assert rows == logs(tmp_path / "whole", "loss_objective").read_text().split()[-1:]  # only the batch after 256


@pytest.mark.skipif(CANNOT_RECORD is not None, reason=str(CANNOT_RECORD))
def test_eval_video_records_the_zero_shot_policy_on_the_target(sources, tmp_path):
    from torchcodec.decoders import VideoDecoder

    summary = transfer(sources / "ggnn", tmp_path / "v", "finetune.frames=0", "eval.video=true", "zero_shot.max_steps=12")
    assert summary["zero_shot_video"] == str(tmp_path / "v" / "logs" / "videos" / "zero_shot_video_0.mp4")
    decoder = VideoDecoder(summary["zero_shot_video"])
    assert 2 <= decoder.metadata.num_frames <= 13  # the reset frame and one per step
    assert decoder[0].shape == (3, 240, 320)


def test_finetuning_starts_from_the_transferred_weights(sources, tmp_path):
    ppo = import_recipe(ROOT / "recipes" / "ppo_centipede.py")
    cfg = ppo.start(_ppo_tiny(tmp_path / "f", "env.legs=6", f"init={sources / 'mlp'}")).cfg
    assert cfg.model == "mlp" and cfg.env.normalize == "element"
    run = ppo.build(cfg, torch.device("cpu"))
    assert not run.env.normalizer.frozen  # the statistics go on updating on the target
    source = load_run(sources / "mlp")
    expected = transfer_policy(source.actor, run.env, normalizer=source.normalizer, mlpaa=True, freeze=False)
    for key, value in expected.state_dict().items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(run.actor.state_dict()[key], value)


def test_a_critic_warm_up_holds_the_actor_and_trains_the_critic(sources, tmp_path):
    ppo = import_recipe(ROOT / "recipes" / "ppo_centipede.py")
    args = ["env.legs=6", f"init={sources / 'none'}", "optim.critic_warmup_frames=128"]
    cfg = ppo.start(_ppo_tiny(tmp_path / "start", *args)).cfg
    torch.manual_seed(cfg.seed)  # as main seeds before it builds: the run's first weights
    start = ppo.build(cfg, torch.device("cpu"))

    def changed(module, run):
        return [k for k, v in module.state_dict().items()
                if isinstance(v, torch.Tensor) and not torch.equal(v, run.state_dict()[k])]

    ppo.main(_ppo_tiny(tmp_path / "warm", *args, "collector.total_frames=128"))  # one batch: all of it warm-up
    warm = load_run(tmp_path / "warm")
    assert not changed(start.actor, warm.actor) and changed(start.critic, warm.critic)
    ppo.main(_ppo_tiny(tmp_path / "after", *args))  # a second batch, after the warm-up: the actor learns
    assert changed(start.actor, load_run(tmp_path / "after").actor)
    for bad in (-128, 100):
        with pytest.raises(ValueError, match=rf"optim.critic_warmup_frames={bad}: 0 \(no warm-up\) or a positive "
                                             r"multiple of collector.frames_per_batch \(128\)"):
            ppo.start(_ppo_tiny(tmp_path / "bad", f"optim.critic_warmup_frames={bad}"))


def test_zero_shot_only_and_no_normalisation(sources, tmp_path):
    summary = transfer(sources / "none", tmp_path / "z", "finetune.frames=0", "env.disabled=true")
    assert summary["normalize"] == "none" and summary["robot"] == "CpCentipede-6" and "curve" not in summary
    assert not (tmp_path / "z" / "finetune").exists()


def test_transfer_errors_name_what_differs(sources, tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="checkpoint=RUN is required"):
        transfer("", tmp_path / "e0")
    with pytest.raises(ValueError, match="was trained with env.normalize=element, and its weights need it; "
                                         "env.normalize=node_type was given"):
        transfer(sources / "ggnn", tmp_path / "e1", "env.normalize=node_type")
    ppo = import_recipe(ROOT / "recipes" / "ppo_centipede.py")
    with pytest.raises(ValueError, match="was trained with model=ggnn, and its weights need it; model=mlp was given"):
        ppo.start(_ppo_tiny(tmp_path / "e2", f"init={sources / 'ggnn'}", "model=mlp"))
    with pytest.raises(ValueError, match="finetune.critic='copy'; allowed: mlpaa, fresh"):
        transfer(sources / "ggnn", tmp_path / "e3", "finetune.critic=copy")
    with pytest.raises(ValueError, match="holds no zero_shot.json"):
        transfer(sources / "ggnn", tmp_path / "e4", f"resume={sources / 'ggnn'}")
    # the fine-tuning's keys are the PPO recipe's, and it refuses a wrong one before the zero-shot starts
    with pytest.raises(ValueError, match="^the fine-tuning: unknown override key 'optim.epoch'; did you mean optim.epochs") as refused:
        transfer(sources / "ggnn", tmp_path / "e5", "optim.epoch=2", "finetune.frames=256")
    assert len(str(refused.value)) < 250  # one line a reader takes in (not the PPO recipe's every key)
    recipe = import_recipe(ROOT / "recipes" / "transfer_centipede.py")

    def refused(*_):  # what the PPO recipe says of finetune.frames=100 (its collector.total_frames)
        raise RecipeRefused("ppo_centipede.py refuses: collector.total_frames=100: must be at least one batch",
                            "collector.total_frames=100: must be at least one batch")

    with monkeypatch.context() as patch:  # said in this recipe's keys
        patch.setattr(recipe, "check_recipe", refused)
        with pytest.raises(ValueError, match="^the fine-tuning: finetune.frames=100: must be at least one batch"):
            recipe.check_finetuning([])
    with pytest.raises(ValueError, match="env.legs=2: the target Centipede has 4 legs or more"):
        transfer(sources / "ggnn", tmp_path / "e8", "env.legs=2")
    with pytest.raises(ValueError, match="collector.total_frames: the fine-tuning's frames are finetune.frames"):
        transfer(sources / "ggnn", tmp_path / "e6", "collector.total_frames=256")
    with pytest.raises(SystemExit) as checked:  # --check: every check, the fine-tuning's included, and nothing written
        transfer(sources / "ggnn", tmp_path / "e7", "finetune.frames=256", "--check")
    assert checked.value.code == 0
    assert not any((tmp_path / f"e{i}").exists() for i in range(8))


def test_transfer_help_lists_every_key(capsys):
    recipe = import_recipe(ROOT / "recipes" / "transfer_centipede.py")
    with pytest.raises(SystemExit) as exit_:
        recipe.main(["--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    for key in ("checkpoint=", "env.legs=8", "zero_shot.episodes=100", "finetune.frames=", "finetune.target_return=",
                "finetune.critic='fresh'", "eval.interval=20000", "optim.lr=0.0001"):
        assert key in text
    keys = text.split("Keys, defaults and meaning:", 1)[1].splitlines()  # after the script's own docstring
    assert all("  " in line.strip() for line in keys if line.strip())  # a doc on every key


def test_the_study_tables_every_normalisation_and_seed_of_finished_runs(tmp_path):
    """train=false over finished runs copied in (summaries written here): one row per
    normalisation, its seeds' numbers in order, and a figure of both."""
    study = import_recipe(ROOT / "recipes" / "transfer_study.py")
    for normalize, base in (("element", 100.0), ("none", 200.0)):
        for seed in (0, 1):
            scratch = tmp_path / "scratch" / f"ggnn-CpCentipede-8-{normalize}-s{seed}"
            moved = tmp_path / "transfer" / f"ggnn-6toCp8-{normalize}-s{seed}"
            for folder in (scratch, moved):
                folder.mkdir(parents=True)
            (scratch / "summary.json").write_text(json.dumps(
                {"curve": [[1000, base + seed, 1.0], [2000, base + 50 + seed, 1.0]], "eval_return_mean": base + 50 + seed}))
            (moved / "summary.json").write_text(json.dumps(
                {"zero_shot": {"return_mean": base + 10 + seed}, "source_zero_shot": {"return_mean": base + 20 + seed},
                 "curve": [[1000, base + 60 + seed, 1.0]], "eval_return_mean": base + 60 + seed}))
    out = study.main(["experiments=[6toCp8]", "normalize=[element,none]", "seeds=[0,1]", "train=false",
                      f"target_return={150 + 50}", f"dir={tmp_path}"])
    rows = {r["normalize"]: r for r in out["rows"]}
    assert list(rows) == ["element", "none"] and all(r["seeds"] == [0, 1] for r in rows.values())
    assert rows["none"]["zero_shot"] == [210.0, 211.0] and rows["none"]["source_own"] == [220.0, 221.0]
    assert rows["none"]["frames_to_target_scratch"] == [1000, 1000] and rows["none"]["frames_to_target_finetuned"] == [0, 0]
    assert rows["element"]["final_scratch"] == [150.0, 151.0] and rows["element"]["frames_to_target_scratch"] == [None, None]
    table = (tmp_path / "study.md").read_text()
    assert "| 6toCp8 | element | 0, 1 | 110, 111 |" in table and "| 6toCp8 | none | 0, 1 | 210, 211 |" in table
    assert out["figures"] == [str(tmp_path / "6toCp8.png")] and (tmp_path / "6toCp8.png").stat().st_size > 1000


def test_the_zero_shot_study_trains_moves_and_tables_each_seed(tmp_path):
    study = import_recipe(ROOT / "recipes" / "zero_shot_study.py")
    source = [arg for arg in _ppo_tiny(tmp_path) if not arg.startswith("logger.dir")] + ["env.legs=4"]
    args = [f"source=[{','.join(source)}]", "name=tiny", "seeds=[0]", "targets=[Cp6]", "episodes=2", "max_steps=20",
            f"dir={tmp_path / 'study'}"]
    out = study.main(args)
    own, cp6 = out["rows"]  # the source's own robot (Centipede-4), evaluated with the first target
    assert own["robot"] == "own" and own["seeds"] == [0] and own["falls"][0] is not None
    assert cp6["robot"] == "CpCentipede-6" and cp6["nervenet"] is None
    assert cp6["shares"] == [cp6["returns"][0] / own["returns"][0]]
    root = tmp_path / "study" / "tiny"
    summary = json.loads((root / "to-Cp6-s0" / "summary.json").read_text())
    assert summary["robot"] == "CpCentipede-6" and summary["zero_shot"]["episodes"] == 2
    assert "| CpCentipede-6 | 0 |" in (root / "study.md").read_text() and (root / "zero_shot.png").stat().st_size > 1000
    assert study.main([*args, "train=false"])["rows"] == out["rows"]  # the same table from the finished runs
    with pytest.raises(ValueError, match=r"targets=\['9x'\]: each is N \(Centipede-N\) or CpN"):
        study.main(["targets=[9x]"])
    with pytest.raises(ValueError, match="seed, logger.dir and resume are the study's to set"):
        study.main(["source=[seed=3]"])


def test_the_zero_shot_table_counts_the_seeds_at_nervenets_number():
    from gnnpolicy.training.study import zero_shot_rows, zero_shot_table

    own = {0: {"return_mean": 2000.0, "terminated_episodes": 1}, 1: {"return_mean": 3000.0, "terminated_episodes": 0}}
    moved = {"Centipede-8": {0: {"return_mean": 1800.0, "terminated_episodes": 5},
                             1: {"return_mean": 1500.0, "terminated_episodes": 40}}}
    own_row, eight = zero_shot_rows(own, moved)
    assert own_row["median"] == 2500.0 and eight["seeds_at_nervenet"] == 1 and eight["nervenet"] == 1674.9
    assert eight["mean_share"] == pytest.approx((0.9 + 0.5) / 2)
    assert "| Centipede-8 | 0, 1 | 1800 (5) / 1500 (40) | 0.70 | 1 of 2 | 1674.9 |" in zero_shot_table([own_row, eight])


def test_the_transfer_study_runs_end_to_end_and_continues(tmp_path, monkeypatch):
    study = import_recipe(ROOT / "recipes" / "transfer_study.py")
    extra = ["collector.frames_per_batch=128", "env.num_envs=2", "optim.minibatch_size=64", "optim.epochs=1",
             "env.eval_envs=2", "eval.max_steps=20", "eval.final_episodes=2", "logger.checkpoint_interval=128",
             "optim.compile=false"]
    args = ["experiments=[6toCp8]", "normalize=[element]", "seeds=[0]", "source_frames=256",
            "finetune_frames=256", "zero_shot_episodes=2", "eval_interval=128", "target_return=-1e9",
            f"dir={tmp_path}", f"extra=[{','.join(extra)}]"]
    out = study.main(args)
    assert [(r["experiment"], r["normalize"]) for r in out["rows"]] == [("6toCp8", "element")]
    assert all(r["frames_to_target_finetuned"] == [0] and r["frames_to_target_scratch"] == [128] for r in out["rows"])
    assert all(isinstance(r["source_own"][0], float) for r in out["rows"])  # the source on its own robot
    assert (tmp_path / "6toCp8.png").stat().st_size > 0 and "| 6toCp8 | element |" in (tmp_path / "study.md").read_text()
    assert json.loads((tmp_path / "transfer" / "ggnn-6toCp8-element-s0" / "summary.json").read_text())["robot"] == "CpCentipede-8"
    mtime = (tmp_path / "sources" / "ggnn-Centipede-6-element-s0" / "summary.json").stat().st_mtime

    class Checked(Exception):
        pass

    def check(*_):
        raise Checked

    with monkeypatch.context() as patch:
        patch.setattr(study, "check_recipe", check)
        assert study.main(args)["rows"] == out["rows"]  # finished runs are kept, not run again, nor checked
        assert study.main([*args, "train=false"])["rows"] == out["rows"]
        with pytest.raises(Checked):  # unless --check asks for it
            study.main([*args, "--check"])
    assert (tmp_path / "sources" / "ggnn-Centipede-6-element-s0" / "summary.json").stat().st_mtime == mtime
    # the table of the same finished runs for another target: frames from the curves, none reached
    rows = study.main([arg if not arg.startswith("target_return") else "target_return=1e9" for arg in args])["rows"]
    assert all(r["frames_to_target_finetuned"] == [None] and r["frames_to_target_scratch"] == [None] for r in rows)
    # train=false: only the seeds whose runs all finished (seed 1 never ran), and nothing trains
    rows = study.main(last_wins(*args, "seeds=[0,1]", "train=false"))["rows"]
    assert [r["seeds"] for r in rows] == [[0]] and not (tmp_path / "sources" / "ggnn-Centipede-6-element-s1").exists()
    table = (tmp_path / "study.md").read_text()
    with pytest.raises(ValueError, match="train=false: no finished runs under"):
        study.main(last_wins(*args, "seeds=[1]", "train=false"))
    assert (tmp_path / "study.md").read_text() == table  # the table of finished runs is kept
    with pytest.raises(ValueError, match="experiments=\\['6to10'\\]: allowed values are 6to8, 8to6, 6toCp8"):
        study.main(["experiments=[6to10]"])
