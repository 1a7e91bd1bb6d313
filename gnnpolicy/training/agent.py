"""A training run's files as objects: rebuild its env and networks, move its policy to a robot.

A gnnpolicy checkpoint (written by the recipes with :func:`gnnpolicy.training.save_checkpoint`) is a
dict of tensors and plain values:

* ``agent``: what the env and networks were built from (:func:`agent_spec`): a PPO actor and
  critic (``algorithm: "ppo"``) or a TD3 actor and Q network (``algorithm: "td3"``);
* ``actor``, ``critic``, ``normalizer``: their state dicts (``normalizer`` is ``{}`` without
  normalisation);
* ``frames``: environment frames trained on; ``config``: the recipe's config;
* the recipe's own training state (optimiser, generators, the envs' state, ...).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
import dataclasses
from dataclasses import dataclass, field

from omegaconf import OmegaConf
from tensordict import TensorDict
from torch import nn

from gnnpolicy.compat import collector_carrier
from gnnpolicy.robots.facts import Segment
from gnnpolicy.factories.graph_env import GraphEnv, make_env
from gnnpolicy.modules.actor_critic import ACTOR_BUILDERS, CRITIC_BUILDERS, make_actor_critic
from gnnpolicy.modules.cnn_gn import REACH_MODELS, make_reach_actor_critic
from gnnpolicy.modules.deterministic import make_td3_actor_critic
from gnnpolicy.modules.weight_transfer import graph_net, load_transferred, mlpaa_transfer
from gnnpolicy.transforms import GraphObservationNorm
from gnnpolicy.training.checkpoint import load_checkpoint
from gnnpolicy.training.guard import NonFiniteError, first_non_finite

__all__ = [
    "Run",
    "centipede",
    "centipede_mix",
    "check_resumable",
    "agent_spec",
    "env_spec",
    "build_env",
    "build_agent",
    "load_run",
    "load_policy",
    "transfer_policy",
    "transfer_critic",
    "CRITIC_RULES",
    "env_state",
    "load_env_state",
    "collector_state",
    "load_collector_state",
    "to_plain",
]


def centipede(legs: int, disabled: bool = False) -> tuple[str, dict, str]:
    """The recipes' robot: ``(env_id, env_kwargs, name)`` of Centipede-``legs``, with NerveNet's
    two back legs' motors removed when ``disabled`` (CpCentipede)."""
    from gnnpolicy.robots.centipede_xml import CP_DISABLED_LEGS, centipede_name, check_num_legs

    kwargs = {"num_legs": check_num_legs(legs)}
    if disabled:
        kwargs["disabled_legs"] = CP_DISABLED_LEGS
    return "gnnpolicy/Centipede-v0", kwargs, centipede_name(legs, kwargs.get("disabled_legs", ()))


def centipede_mix(legs: Sequence[int], disabled: bool | Sequence[bool] = False) -> tuple[str, list[dict], str]:
    """Several recipes' robots at once (:func:`gnnpolicy.make_mixed_env`): ``(env_id, bodies, name)``,
    the bodies sorted by size (the largest last), ``disabled`` one bool for all or one per robot;
    the name joins theirs (``Centipede-4+6+8``, ``Centipede-6+Cp8``)."""
    legs = [int(n) for n in legs]
    listed = OmegaConf.is_list(disabled) or (isinstance(disabled, Sequence) and not isinstance(disabled, str))
    flags = [disabled] * len(legs) if isinstance(disabled, bool) else list(disabled) if listed else None
    if flags is None or not all(isinstance(f, bool) for f in flags):
        raise ValueError(f"env.disabled={disabled!r}: true, false, or one of them per robot")
    if not legs or len(flags) != len(legs):
        raise ValueError(f"env.legs={legs} with env.disabled={flags}: give at least one robot, and one "
                         "disabled flag for all or one per robot")
    robots = sorted(zip(legs, flags), key=lambda r: (r[0], not r[1]))
    if len(set(robots)) < len(robots):
        raise ValueError(f"the robots {robots} (legs, disabled) repeat one: give each once")
    from gnnpolicy.factories.mixed_env import mixed_name

    made = [centipede(n, f) for n, f in robots]
    return made[0][0], [kwargs for _, kwargs, _ in made], mixed_name([name for _, _, name in made])


#: The recipes' config keys behind the agent spec's entries that a resume refuses to change.
SPEC_KEYS = {"env_kwargs.num_legs": "env.legs", "env_kwargs.disabled_legs": "env.disabled",
             "normalize": "env.normalize", "bodies": "env.legs, env.disabled"}


def check_resumable(checkpoint: dict, agent_now: dict, total_frames: int, *, finished: bool = True) -> None:
    """Raise unless a run whose checkpoint is ``checkpoint`` can go on with the robot and
    networks ``agent_now`` (a recipe's agent spec: every key it gives must match the saved one)
    up to ``total_frames``. A run stopped after its last batch's checkpoint but before its end
    (``finished=False``: no ``summary.json``) may resume at its own total, to finish."""
    now, saved = to_plain(agent_now), checkpoint["agent"]

    def named(entry: str) -> str:  # with the config key that sets it, where one does
        return f"{entry} ({SPEC_KEYS[entry]})" if entry in SPEC_KEYS else entry

    changed = []
    for key, value in now.items():
        if not isinstance(value, dict):
            if value != saved.get(key):
                changed.append(f"{named(key)}: {saved.get(key)!r}, now {value!r}")
            continue
        old = saved.get(key) or {}  # a section (actor_kwargs): the entries it gives that differ, by name;
        # the robot's either way (Centipede-6 has no disabled_legs, CpCentipede-6 has its two)
        entries = [*value, *(k for k in old if k not in value and old[k] and key == "env_kwargs")]
        changed += [f"{named(f'{key}.{k}')}: {old.get(k)!r}, now {value.get(k)!r}" for k in entries
                    if value.get(k) != old.get(k)]
    if changed:
        raise ValueError("the run's robot and networks cannot change on resume: " + "; ".join(changed))
    if checkpoint["frames"] > total_frames or (checkpoint["frames"] == total_frames and finished):
        raise ValueError(f"the run already has {checkpoint['frames']} frames; pass collector.total_frames=N "
                         f"with N > {checkpoint['frames']}")


def agent_spec(env: GraphEnv, actor: nn.Module, critic: nn.Module) -> dict:
    """What :func:`build_agent` needs to build ``env``, ``actor`` and ``critic`` again, as plain
    values (for checkpoints)."""
    (model, actor_kwargs), (critic_kind, critic_kwargs) = actor.build_args, critic.build_args
    return {**env_spec(env), "algorithm": _algorithm(actor), "model": model, "actor_kwargs": to_plain(actor_kwargs),
            "critic": critic_kind, "critic_kwargs": to_plain(critic_kwargs)}


def _algorithm(actor: nn.Module) -> str:
    """``"td3"`` for a deterministic actor of :func:`make_td3_actor_critic`, ``"ppo"`` otherwise."""
    return getattr(actor, "algorithm", "ppo")


def env_spec(env: GraphEnv) -> dict:
    """What :func:`build_env` needs to make ``env`` again (robot, normalisation, time limit,
    graph options), as plain values."""
    graph_kwargs = env.make_args["graph_kwargs"]
    if any(callable(v) for v in graph_kwargs.values()):
        raise ValueError(
            f"this env was made with graph_kwargs {graph_kwargs}, which hold a function: it cannot be saved "
            "in a checkpoint; give node_types as a dict of names"
        )
    layout = env.make_args["layout"]
    bodies = {"bodies": to_plain(env.bodies)} if hasattr(env, "bodies") else {}  # several robots: make_mixed_env
    return {**bodies,
        "env_id": env.env_id,
        "env_kwargs": to_plain(env.env_kwargs),
        "normalize": None if env.normalizer is None else env.normalizer.mode,
        "max_episode_steps": env.make_args["max_episode_steps"],
        "graph_kwargs": to_plain(graph_kwargs),
        "layout": None if layout is None else [dataclasses.asdict(segment) for segment in layout],
    }


def to_plain(value):
    """Tuples to lists, recursively: the form in which checkpoints hold specs."""
    if isinstance(value, dict):
        return {k: to_plain(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [to_plain(v) for v in value]
    return value


def _tuples(kwargs: dict) -> dict:
    """Lists back to tuples (checkpoints store tuples as lists)."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in kwargs.items()}


def build_env(spec: dict, *, num_envs: int = 1, seed: int | None = None, device=None,
              num_threads: int | None = None) -> GraphEnv:
    """The env of an :func:`env_spec` (or :func:`agent_spec`), with ``num_envs`` copies stepped
    on ``num_threads`` threads (default: one per core); of several robots (``bodies``), the
    :func:`gnnpolicy.make_mixed_env` of them."""
    layout = spec.get("layout")
    common = dict(normalize=spec["normalize"], seed=seed, device=device, num_threads=num_threads,
                  max_episode_steps=spec.get("max_episode_steps"), graph_kwargs=_tuples(spec.get("graph_kwargs") or {}),
                  layout=None if layout is None else [Segment(**segment) for segment in layout])
    if spec.get("bodies"):
        from gnnpolicy.factories.mixed_env import make_mixed_env

        return make_mixed_env(spec["env_id"], [_tuples(body) for body in spec["bodies"]], num_envs, **common)
    return make_env(spec["env_id"], num_envs, **common, **_tuples(spec["env_kwargs"]))


def build_agent(spec: dict, *, num_envs: int = 1, seed: int | None = None, device=None,
                num_threads: int | None = None):
    """``(env, actor, critic)`` built from an :func:`agent_spec` (untrained)."""
    env = build_env(spec, num_envs=num_envs, seed=seed, device=device, num_threads=num_threads)
    if spec.get("algorithm", "ppo") == "td3":
        actor, critic = make_td3_actor_critic(spec["model"], env, **_tuples(spec["actor_kwargs"]))
        return env, actor, critic
    if spec.get("bodies"):
        from gnnpolicy.modules.mixed_ggnn import make_mixed_actor_critic

        actor, critic = make_mixed_actor_critic(spec["model"], env, spec["critic"], actor_kwargs=_tuples(spec["actor_kwargs"]),
                                                critic_kwargs=_tuples(spec["critic_kwargs"]))
        return env, actor, critic
    if spec["model"] in REACH_MODELS and _is_reaching_task(env):  # CNN-GN and its baselines ("mlp" is one too)
        actor, critic = make_reach_actor_critic(spec["model"], env, **_tuples(spec["actor_kwargs"]))
        return env, actor, critic
    actor, critic = make_actor_critic(spec["model"], env, spec["critic"], actor_kwargs=_tuples(spec["actor_kwargs"]),
                                      critic_kwargs=_tuples(spec["critic_kwargs"]))
    return env, actor, critic


def _is_reaching_task(env: GraphEnv) -> bool:
    from gnnpolicy.envs.reach import ReachEnv

    return isinstance(env.base_env.envs[0], ReachEnv)


@dataclass
class Run:
    """A run loaded from its checkpoint: its env (normaliser loaded and frozen), trained networks
    and config."""

    env: GraphEnv
    actor: nn.Module
    critic: nn.Module
    config: dict
    frames: int
    checkpoint: dict = field(repr=False)

    @property
    def normalizer(self) -> GraphObservationNorm | None:
        return self.env.normalizer


def load_run(run: str | os.PathLike | dict, *, num_envs: int = 1, seed: int | None = None, device="cpu",
             checkpoint: str = "checkpoint.pt") -> Run:
    """Load a run folder (its ``checkpoint.pt``, or ``checkpoint="best.pt"``), a checkpoint file or
    an already loaded checkpoint dict: the env of its robot with ``num_envs`` copies (of a run on
    several robots, at least one of each), and its actor and critic with their trained weights.

    Example:
        >>> run = load_run("runs/ppo_centipede/ggnn-mlp-critic-Centipede-6-s0")  # doctest: +SKIP
        >>> returns = gnnpolicy.training.evaluate(run.env, run.actor)  # doctest: +SKIP
    """
    state = run if isinstance(run, dict) else load_checkpoint(_checkpoint_path(run, checkpoint), map_location=device)
    missing = [key for key in ("agent", "actor", "critic", "normalizer") if key not in state]
    if missing:
        raise ValueError(f"this checkpoint has no {missing}: it was written by an older gnnpolicy, whose runs "
                         "the current version cannot rebuild")
    check_networks_finite(state, "this checkpoint" if isinstance(run, dict) else _checkpoint_path(run, checkpoint))
    bodies = state["agent"].get("bodies") or []  # a run of several robots: one copy of each at least
    env, actor, critic = build_agent(state["agent"], num_envs=max(num_envs, len(bodies)), seed=seed, device=device)
    actor.load_state_dict(state["actor"])
    critic.load_state_dict(state["critic"])
    if env.normalizer is not None:
        env.normalizer.load_state_dict(state["normalizer"])
        env.normalizer.freeze()
    return Run(env, actor.to(device), critic.to(device), state.get("config", {}), int(state.get("frames", 0)), state)


def check_networks_finite(state: dict, where: str) -> None:
    """Raise :class:`~gnnpolicy.training.guard.NonFiniteError` naming the first tensor of the actor,
    critic or normaliser of a loaded checkpoint ``state`` (from ``where``) with a NaN or infinite
    entry: a policy with such weights acts NaN, so it is refused before anything runs."""
    for key in ("actor", "critic", "normalizer"):
        bad = first_non_finite(state.get(key))
        if bad is not None:
            raise NonFiniteError(f"{where}: its {key}.{bad} has non-finite entries; a run that went wrong cannot be "
                                 "loaded (take a copy of an earlier checkpoint, or the run's best.pt)")


def _checkpoint_path(run, name: str):
    path = os.fspath(run)
    return os.path.join(path, name) if os.path.isdir(path) else path


def transfer_policy(actor: nn.Module, env: GraphEnv, *, normalizer: GraphObservationNorm | None = None,
                    freeze: bool = True, mlpaa: bool = False) -> nn.Module:
    """The trained ``actor`` for the robot of ``env``: another size, disabled legs, or the same robot.

    Builds an actor of the same kind and sizes for ``env``'s graph and loads ``actor``'s weights
    into it: a GGNN's weights are per node type, so they fit any robot of its type vocabulary;
    an MLP's move to another robot only with ``mlpaa=True`` (NerveNet's MLPAA rule,
    :mod:`gnnpolicy.modules.weight_transfer`: weights of inputs and outputs the source lacked start at
    zero). With ``normalizer`` (the source env's), its statistics move to ``env``'s normaliser by
    :meth:`GraphObservationNorm.transfer_to` (nodes by name, new nodes the mean of their type's),
    frozen unless ``freeze=False``; it is required when ``env`` normalises.

    Example:
        >>> import gnnpolicy
        >>> env6 = gnnpolicy.make_env("gnnpolicy/Centipede-6-v0", num_envs=2)
        >>> actor6 = gnnpolicy.make_ggnn_actor(env6)
        >>> env8 = gnnpolicy.make_env("gnnpolicy/Centipede-8-v0", num_envs=2)
        >>> actor8 = gnnpolicy.transfer_policy(actor6, env8, normalizer=env6.normalizer)
        >>> actor8(env8.reset())["action"].shape
        torch.Size([2, 22])
    """
    if not hasattr(actor, "build_args"):
        raise TypeError("transfer_policy takes an actor made by gnnpolicy's builders (make_ggnn_actor, ...)")
    model, kwargs = actor.build_args
    if _algorithm(actor) == "td3":
        new = make_td3_actor_critic(model, env, **_tuples(kwargs))[0]
    else:
        new = ACTOR_BUILDERS[model](env, **_tuples(kwargs))
    _move_weights(actor, new, model, mlpaa, "actor")
    _move_statistics(env, normalizer, freeze)
    return new.to(next(actor.parameters()).device)


CRITIC_RULES = ("mlpaa", "fresh")


def transfer_critic(critic: nn.Module, env: GraphEnv, *, mlp: str = "fresh") -> nn.Module:
    """A trained PPO ``critic`` (state value) for the robot of ``env``, to fine-tune with.

    A GGNN critic moves as the GGNN actor does. An MLP critic is tied to its robot's observation
    size: ``mlp="fresh"`` (the default: it fine-tuned better, docs/transfer.md)
    starts a new, untrained one for ``env``, ``mlp="mlpaa"`` moves it by NerveNet's MLPAA rule (on the same robot the weights are kept either way). The
    normaliser's statistics move with :func:`transfer_policy`.
    """
    if mlp not in CRITIC_RULES:
        raise ValueError(f"mlp={mlp!r}: allowed {', '.join(CRITIC_RULES)}")
    if not hasattr(critic, "build_args"):
        raise TypeError("transfer_critic takes a critic made by gnnpolicy's builders (make_ggnn_critic, ...)")
    kind, kwargs = critic.build_args
    new = CRITIC_BUILDERS[kind](env, **_tuples(kwargs))
    same_robot = graph_net(critic).check.graph.same_robot(env.graph)
    if kind == "mlp" and mlp == "fresh" and not same_robot:
        return new.to(next(critic.parameters()).device)
    _move_weights(critic, new, kind, True, "critic")
    return new.to(next(critic.parameters()).device)


def _move_weights(source: nn.Module, target: nn.Module, kind: str, mlpaa: bool, role: str) -> None:
    source_graph, target_graph = graph_net(source).check.graph, graph_net(target).check.graph
    if kind == "ggnn" and tuple(source_graph.type_vocabulary) != tuple(target_graph.type_vocabulary):
        raise ValueError(
            f"the {role}'s GGNN has weights for the node types {list(source_graph.type_vocabulary)} "
            f"({source_graph.name or 'its robot'}); {target_graph.describe()} has the node types "
            f"{list(target_graph.type_vocabulary)}: a GGNN moves only between robots of one type vocabulary"
        )
    if kind == "ggnn" or source_graph.same_robot(target_graph):
        load_transferred(target, source.state_dict(), what=f"the {kind} {role} for {target_graph.describe()}")
    elif mlpaa:
        mlpaa_transfer(source, target)
    else:
        raise ValueError(
            f"an {kind} {role} is tied to the robot it was built for, {source_graph.describe()}; "
            f"{target_graph.describe()} is another. GGNNs move between robots as they are; an MLP moves "
            "by NerveNet's MLPAA rule with mlpaa=True"
        )


def _move_statistics(env: GraphEnv, normalizer: GraphObservationNorm | None, freeze: bool) -> None:
    if normalizer is None and env.normalizer is not None:
        raise ValueError(
            "env normalises its node features, but no statistics came with the policy: pass the source env's "
            "normalizer=... (or make env with normalize=None for a policy trained without normalisation)"
        )
    if normalizer is not None:
        if env.normalizer is None:
            raise ValueError("the policy was trained on normalised features, but env has no normaliser: "
                             f"make it with normalize={normalizer.mode!r}")
        if env.normalizer.mode != normalizer.mode:
            raise ValueError(f"the policy's normaliser is per {normalizer.mode!r}, env's per {env.normalizer.mode!r}; "
                             f"make env with normalize={normalizer.mode!r}")
        env.normalizer.load_state_dict(normalizer.transfer_to(env.obs_map).state_dict())
        if freeze:
            env.normalizer.freeze()
        else:
            env.normalizer.unfreeze()


def load_policy(run: str | os.PathLike | dict, env: GraphEnv, *, freeze: bool = True,
                checkpoint: str = "checkpoint.pt", mlpaa: bool = False) -> nn.Module:
    """A run's trained actor for ``env``'s robot, with the run's normaliser statistics moved to
    ``env`` (frozen): one call for evaluation or transfer to another Centipede (an MLP actor to
    another robot with ``mlpaa=True``: :func:`transfer_policy`).

    Example:
        >>> env8 = gnnpolicy.make_env("gnnpolicy/Centipede-8-v0", num_envs=10)  # doctest: +SKIP
        >>> actor = gnnpolicy.load_policy("runs/ppo_centipede/ggnn-mlp-critic-Centipede-6-s0", env8)  # doctest: +SKIP
    """
    source = load_run(run, checkpoint=checkpoint)
    try:
        return transfer_policy(source.actor, env, normalizer=source.normalizer, freeze=freeze, mlpaa=mlpaa)
    finally:
        source.env.close()


# ------------------------------------------------------------------ training state
def env_state(env: GraphEnv) -> dict:
    """Everything an env needs to go on exactly after a restart: each copy's physics, step
    counter and generator (:meth:`BatchedMujocoEnv.get_sim_state`) and the transforms' state."""
    return {"sim": env.base_env.get_sim_state(), "transforms": env.transform.state_dict()}


def load_env_state(env: GraphEnv, state: dict) -> None:
    env.base_env.set_sim_state(state["sim"])
    env.transform.load_state_dict(state["transforms"])


def collector_state(collector) -> dict:
    """The tensordict a TorchRL ``Collector`` steps from next (the envs' last observations and
    running episode returns), as plain tensors."""
    return collector_carrier(collector).to_dict()


def load_collector_state(collector, state: dict) -> None:
    carrier = collector_carrier(collector)
    carrier.update(TensorDict(state, batch_size=carrier.batch_size, device=carrier.device))



def load_source_weights(source_run: str | os.PathLike, env: GraphEnv, actor: nn.Module, critic: nn.Module, *,
                        critic_rule: str = "fresh") -> None:
    """Fine-tuning's start: load the actor and critic of the PPO run ``source_run`` into ``actor``
    and ``critic`` (built for ``env``'s robot), moved by :func:`transfer_policy` (MLPAA for an
    MLP, the normaliser's statistics by node name, not frozen: they go on updating) and
    :func:`transfer_critic` (``critic_rule``)."""
    source = load_run(source_run)
    try:
        actor.load_state_dict(transfer_policy(source.actor, env, normalizer=source.normalizer, freeze=False,
                                              mlpaa=True).state_dict())
        critic.load_state_dict(transfer_critic(source.critic, env, mlp=critic_rule).state_dict())
    finally:
        source.env.close()
