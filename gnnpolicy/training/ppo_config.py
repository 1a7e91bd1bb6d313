"""The checks and the derived values of the PPO Centipede recipe's config
(``recipes/ppo_centipede.py``), written once: which robot or robots, the agent spec a
checkpoint keeps, the networks a fine-tuned run (``init=``) takes from its source, and the
learning-rate schedule a resumed run goes on with."""

from __future__ import annotations

import os

from omegaconf import DictConfig, OmegaConf

from gnnpolicy.factories.mixed_env import MIXED_NORM_MODES
from gnnpolicy.modules.actor_critic import ACTION_DISTRIBUTIONS, MODELS
from gnnpolicy.training.agent import CRITIC_RULES, centipede, centipede_mix, check_networks_finite
from gnnpolicy.training.checkpoint import load_checkpoint
from gnnpolicy.training.collectors import BACKENDS, LAUNCHERS
from gnnpolicy.training.config import check_all, check_counts, ppo_checks
from gnnpolicy.training.precision import PRECISIONS
from gnnpolicy.transforms import NORM_MODES

__all__ = ["PPO_RESUME_KEYS", "several_robots", "robot", "ppo_agent_spec", "prepare_ppo_config", "source_networks",
           "run_folder_name"]

#: What a PPO training checkpoint holds for an exact resume.
PPO_RESUME_KEYS = ("config", "agent", "actor", "critic", "optimizer", "normalizer", "rng", "env_state", "collector_state",
                   "sampler", "evaluation", "episodes", "lr_schedule", "frames")


def several_robots(cfg: DictConfig) -> bool:
    """Whether ``env.legs`` lists several robots (one policy trained on all of them at once)."""
    return OmegaConf.is_list(cfg.env.legs) or isinstance(cfg.env.legs, (list, tuple))


def robot(cfg: DictConfig) -> tuple[str, dict, str]:
    """The env id, its keyword arguments and the robot's name for ``cfg.env`` (of several
    robots: the largest's keyword arguments and all their names)."""
    if not several_robots(cfg):
        return centipede(cfg.env.legs, cfg.env.disabled)
    env_id, bodies, name = centipede_mix(list(cfg.env.legs), cfg.env.disabled)
    return env_id, bodies[-1], name


def run_folder_name(cfg: DictConfig) -> str:
    """A new run's default folder: ``runs/ppo_centipede/<model>-<critic>-critic-<robot>-s<seed>``."""
    return f"runs/ppo_centipede/{cfg.model}-{cfg.critic}-critic-{robot(cfg)[2]}-s{cfg.seed}"


def ppo_agent_spec(cfg: DictConfig) -> dict:
    """The robot and networks of ``cfg``, as the agent spec that checkpoints keep (:mod:`gnnpolicy.training.agent`)."""
    env_id, env_kwargs, _ = robot(cfg)
    bodies = {"bodies": centipede_mix(list(cfg.env.legs), cfg.env.disabled)[1]} if several_robots(cfg) else {}
    policy = {"distribution": cfg.policy.distribution, "init_log_std": cfg.policy.init_log_std}
    ggnn = {"hidden_size": cfg.ggnn.hidden_size}
    mlp = {"hidden_sizes": list(cfg.mlp.hidden_sizes)}
    return {
        **bodies, "env_id": env_id, "env_kwargs": env_kwargs,
        "normalize": None if cfg.env.normalize == "none" else cfg.env.normalize, "model": cfg.model,
        "actor_kwargs": {**policy, **ggnn, "num_steps": cfg.ggnn.num_steps} if cfg.model == "ggnn" else {**policy, **mlp},
        "critic": cfg.critic,
        "critic_kwargs": {**ggnn, "num_steps": cfg.ggnn.critic_steps} if cfg.critic == "ggnn" else mlp,
    }


#: What robots of several sizes need where the config leaves them out (``critic`` and
#: ``env.normalize`` given as ``null``): the one-robot defaults are NerveNet's.
ONE_ROBOT_DEFAULTS = {"critic": "mlp", "env.normalize": "element"}
SEVERAL_ROBOTS_DEFAULTS = {"critic": "ggnn", "env.normalize": "node_type"}


def prepare_ppo_config(cfg: DictConfig, argv: list[str]) -> DictConfig:
    """Every check of the PPO Centipede recipe's config, before anything is written, and the
    defaults that depend on other keys: ``critic`` and ``env.normalize`` left ``null`` become
    :data:`ONE_ROBOT_DEFAULTS` or, with a list of legs, :data:`SEVERAL_ROBOTS_DEFAULTS`; with
    ``init=RUN`` (fine-tuning) the networks and normalisation are the source's."""
    if cfg.init and not cfg.resume:
        cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(source_networks(load_checkpoint(cfg.init), argv, cfg.init)))
    for key, value in (SEVERAL_ROBOTS_DEFAULTS if several_robots(cfg) else ONE_ROBOT_DEFAULTS).items():
        if OmegaConf.select(cfg, key) is None:
            OmegaConf.update(cfg, key, value)
    if several_robots(cfg):
        _check_several_robots(cfg)
    elif not isinstance(cfg.env.disabled, bool):
        raise ValueError(f"env.disabled={cfg.env.disabled!r}: true or false (a list only with a list of legs)")
    for key in ("model", "critic"):
        if cfg[key] not in MODELS:
            raise ValueError(f"{key}={cfg[key]!r} is not a model; allowed: {', '.join(MODELS)}"
                             + (", null (mlp for one robot, ggnn for several)" if key == "critic" else ""))
    legs = list(cfg.env.legs) if several_robots(cfg) else [cfg.env.legs]
    if not all(isinstance(n, int) and n >= 4 for n in legs):
        raise ValueError(f"env.legs={cfg.env.legs!r}: a Centipede has 4 legs or more (a list for several robots)")
    check_counts(cfg, ("env.num_envs", "env.eval_envs", "eval.final_episodes", "eval.max_steps", "collector.frames_per_batch",
                       "optim.minibatch_size", "optim.epochs", "eval.interval", "logger.checkpoint_interval"))
    check_all(ppo_checks(cfg) + [
        (cfg.env.normalize in (*NORM_MODES, "none"),
         f"env.normalize={cfg.env.normalize!r}; allowed: {', '.join(NORM_MODES)}, none"),
        (cfg.init_critic in CRITIC_RULES, f"init_critic={cfg.init_critic!r}; allowed: {', '.join(CRITIC_RULES)}"),
        (cfg.optim.precision in PRECISIONS, f"optim.precision={cfg.optim.precision!r}; allowed: {', '.join(PRECISIONS)}"),
        (cfg.policy.distribution in ACTION_DISTRIBUTIONS,
         f"policy.distribution={cfg.policy.distribution!r}; allowed: {', '.join(ACTION_DISTRIBUTIONS)}"),
        (cfg.optim.critic_warmup_frames >= 0 and cfg.optim.critic_warmup_frames % cfg.collector.frames_per_batch == 0,
         f"optim.critic_warmup_frames={cfg.optim.critic_warmup_frames}: 0 (no warm-up) or a positive multiple of "
         f"collector.frames_per_batch ({cfg.collector.frames_per_batch}): the warm-up is whole batches"),
        (cfg.collector.workers >= 1 and cfg.env.num_envs % cfg.collector.workers == 0,
         f"collector.workers={cfg.collector.workers}: must be at least 1 and divide env.num_envs ({cfg.env.num_envs})"),
        (cfg.collector.backend in BACKENDS,
         f"collector.backend={cfg.collector.backend!r}; allowed: {', '.join(BACKENDS)}"),
        (cfg.collector.launcher in LAUNCHERS,
         f"collector.launcher={cfg.collector.launcher!r}; allowed: {', '.join(LAUNCHERS)}"),
    ])
    return cfg


def _check_several_robots(cfg: DictConfig) -> None:
    legs = list(cfg.env.legs)
    if (cfg.model, cfg.critic) != ("ggnn", "ggnn") or cfg.env.normalize not in (*MIXED_NORM_MODES, "none"):
        raise ValueError(
            f"env.legs={legs}: robots of several sizes train a GGNN actor and critic (model=ggnn critic=ggnn, the "
            f"defaults then) with env.normalize=node_type or none; got model={cfg.model} critic={cfg.critic} "
            f"env.normalize={cfg.env.normalize}" + (f" (those of init={cfg.init})" if cfg.init else ""))
    if cfg.eval.video:
        raise ValueError("eval.video=true records one robot; with several (env.legs a list) it is not supported")
    if cfg.collector.backend in ("distributed", "ray") and cfg.env.normalize != "none":
        raise ValueError(f"collector.backend={cfg.collector.backend} with several robots (env.legs={legs}) "
                         "needs env.normalize=none: the learner normalises remote batches with one robot's normaliser")
    workers = max(cfg.collector.workers, 1)
    for key, value in (("env.num_envs", cfg.env.num_envs // workers), ("env.eval_envs", cfg.env.eval_envs),
                       ("eval.final_episodes", cfg.eval.final_episodes)):
        if value < len(legs):
            per = " per collector worker" if key == "env.num_envs" and workers > 1 else ""
            raise ValueError(f"{key}={OmegaConf.select(cfg, key)}: env.legs={legs} needs at least one copy of each of "
                             f"its {len(legs)} robots{per}")


def source_networks(source: dict, argv, path: str) -> list[str]:
    """The keys of ``init``'s networks and normalisation (``key=value``): a fine-tuned run keeps
    them; a key given now that differs raises, naming both values."""
    spec = source.get("agent")
    check_networks_finite(source, os.path.join(path, "checkpoint.pt") if os.path.isdir(path) else path)
    if spec is None or spec.get("algorithm", "ppo") != "ppo":
        raise ValueError(f"init={path} is not a PPO run of this recipe (its checkpoint holds "
                         f"{'no agent' if spec is None else spec.get('algorithm') + ' networks'}); PPO fine-tunes PPO runs")
    actor, critic = spec["actor_kwargs"], spec["critic_kwargs"]
    keys = {"model": spec["model"], "critic": spec["critic"], "env.normalize": spec["normalize"] or "none",
            "policy.distribution": actor["distribution"], "policy.init_log_std": actor["init_log_std"]}
    for kind, kwargs, steps in ((spec["model"], actor, "ggnn.num_steps"), (spec["critic"], critic, "ggnn.critic_steps")):
        if kind == "ggnn":
            keys |= {"ggnn.hidden_size": kwargs["hidden_size"], steps: kwargs["num_steps"]}
        else:
            keys["mlp.hidden_sizes"] = list(kwargs["hidden_sizes"])
    given = OmegaConf.from_dotlist([arg for arg in argv if arg.split("=")[0] in keys])
    for key, value in keys.items():
        now = OmegaConf.select(given, key)
        if now is not None and (list(now) if OmegaConf.is_list(now) else now) != value:
            raise ValueError(f"init={path} was trained with {key}={value}, and its weights need it; "
                             f"{key}={now} was given")
    return [f"{key}={value}" for key, value in keys.items()]
