"""Hydra-style ``key=value`` overrides of a dataclass config (OmegaConf, as Hydra uses)."""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass
import inspect
import io
import sys
import tokenize
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

from gnnpolicy.training.guard import NonFiniteError

__all__ = ["refusing", "is_refusal", "check_extra", "EvalConfig", "LoggerConfig", "PPOLossConfig", "exit_if_checked", "check_all", "check_counts", "ppo_checks", "parse_overrides", "flat_keys", "config_help", "field_docs"]

HELP_FLAGS = ("-h", "--help")
#: Spellings that OmegaConf's YAML reads as a boolean: refused unquoted, so that
#: ``env.disabled=yes`` is not taken for ``true`` nor ``logger.backend=on`` for ``'True'`` without
#: a word (``true``/``false`` write a boolean, ``key='on'`` the string).
YAML_BOOLEANS = ("yes", "no", "on", "off")
_ABSENT = object()
#: Run every check of the overrides, print the config that would run, write nothing, exit 0.
CHECK_FLAG = "--check"


@dataclass
class EvalConfig:
    """The ``eval`` section every recipe shares (a recipe may give it other defaults)."""

    interval: int = 100_000  # frames between deterministic evaluations
    max_steps: int = 1000  # steps per evaluation episode
    final_episodes: int = 20  # episodes of the evaluation at the end of the run
    video: bool = False  # an MP4 of one deterministic episode of the final policy (logs/videos; needs the video extra)


@dataclass
class LoggerConfig:
    """The ``logger`` section every recipe shares (a recipe may give it other defaults)."""

    backend: str = "csv"  # csv | tensorboard | wandb
    dir: str = ""  # the run folder; default: runs/<recipe>/<model>-...-s<seed> (the recipe's docstring names it)
    checkpoint_interval: int = 50_000  # frames between checkpoints (a kill loses at most this)



@dataclass
class PPOLossConfig:
    """The ``loss`` section of the PPO recipes (each gives ``reward_scale`` its own default)."""

    gamma: float = 0.99  # discount
    gae_lambda: float = 0.95  # GAE lambda
    clip_epsilon: float = 0.2  # PPO clip range
    critic_coeff: float = 0.5  # weight of the value loss
    entropy_coeff: float = 0.0  # weight of the entropy bonus
    reward_scale: float = 1.0  # rewards times this for the critic and GAE, logged returns unscaled


_REFUSAL = "gnnpolicy_refused_before_writing"


#: What a check raises to refuse an input (``DamagedCheckpoint`` is a ``ValueError``).
REFUSAL_TYPES: tuple[type[BaseException], ...] = (ValueError, FileNotFoundError, NonFiniteError)


@contextmanager
def refusing() -> Iterator[None]:
    """Mark a refusal raised inside (a ``ValueError``, a ``FileNotFoundError``, a
    ``NonFiniteError``) as a refusal of a command's input, made before anything was written: a
    recipe's command (:func:`gnnpolicy.training.run.run_command`) prints its message
    (``ValueError: <what was wrong and what is allowed>``) without the traceback above it. Other
    errors (a bug) keep their traceback."""
    try:
        yield
    except Exception as err:
        if isinstance(err, REFUSAL_TYPES):
            setattr(err, _REFUSAL, True)
        raise


def is_refusal(err: BaseException) -> bool:
    """Whether ``err`` was raised inside :func:`refusing`."""
    return getattr(err, _REFUSAL, False)


def exit_if_checked(argv: Sequence[str], cfg: DictConfig, would: str) -> None:
    """With ``--check`` in ``argv``: print the config that would run and ``# checked: would
    <would>``, and exit with 0 (every check has passed by then; nothing was written)."""
    if CHECK_FLAG in argv:
        print(OmegaConf.to_yaml(cfg) + f"# checked: would {would}", flush=True)
        sys.exit(0)


def _takes_any_key(cfg: DictConfig, key: str) -> bool:
    """Whether section ``key`` of ``cfg`` is a plain ``dict`` (any key allowed), not a dataclass."""
    return isinstance(cfg[key], DictConfig) and OmegaConf.get_type(cfg, key) is dict


def open_sections(cfg: DictConfig) -> list[DictConfig]:
    """The sections of a structured config typed as a plain ``dict`` (any key allowed)."""
    found = []
    for key in cfg.keys():
        if isinstance(cfg[key], DictConfig):
            found += [cfg[key]] if _takes_any_key(cfg, key) else open_sections(cfg[key])
    return found


def flat_keys(cfg: DictConfig, prefix: str = "", *, wildcards: bool = False) -> list[str]:
    """All dotted leaf keys of a config: ``["env.legs", "env.num_envs", ...]``; with ``wildcards``,
    ``"optim.*"`` after the keys of a section that takes any key."""
    keys = []
    for key in cfg.keys():
        name = f"{prefix}{key}"
        if isinstance(cfg[key], DictConfig):
            keys += flat_keys(cfg[key], f"{name}.", wildcards=wildcards)
            keys += [f"{name}.*"] if wildcards and _takes_any_key(cfg, key) else []
        else:
            keys.append(name)
    return keys


def parse_overrides(defaults, argv: Sequence[str]) -> DictConfig:
    """Merge ``key=value`` overrides into a structured (dataclass) config.

    Values are typed by the dataclass: ``collector.total_frames=1e6`` is an error,
    ``collector.total_frames=1000000`` is not. Unknown keys (with the nearest keys when some are
    close), badly typed values and a key given twice raise a ``ValueError`` that says what is
    allowed. ``-h`` or ``--help`` prints the script's docstring
    (up to its examples) and :func:`config_help`, and exits. ``--check`` is left to the caller
    (``start_run`` acts on it); a field typed ``dict`` takes any key (a section passed on to
    another recipe, which checks it).

    Example:
        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class Config:
        ...     legs: int = 6
        ...     seed: int = 0
        >>> parse_overrides(Config, ["legs=8"]).legs
        8
    """
    if any(arg in HELP_FLAGS for arg in argv):
        module = sys.modules.get(getattr(defaults, "__module__", None))
        doc = (module.__doc__ or "") if module is not None else ""
        if doc.strip():  # what the script is and does: its docstring's first paragraphs, up to its examples
            print(doc.strip().split("\n\n    python")[0].strip() + "\n")
        print(config_help(defaults))
        sys.exit(0)
    argv = [arg for arg in argv if arg != CHECK_FLAG]
    cfg = OmegaConf.structured(defaults)
    OmegaConf.set_struct(cfg, True)
    for section in open_sections(cfg):
        OmegaConf.set_struct(section, False)
    given: dict[str, list[str]] = {}  # each key's overrides, to refuse a key given twice
    for arg in argv:
        if arg.startswith("-") and "=" not in arg:  # a flag: --help and --check are the only ones
            flag = difflib.get_close_matches(arg, [*HELP_FLAGS, CHECK_FLAG], n=1, cutoff=0.6)
            keys = [k for k in flat_keys(cfg) if k.split(".")[-1] == arg.lstrip("-")]
            if flag:
                raise ValueError(f"unknown flag {arg!r}; did you mean {flag[0]}?")
            raise ValueError(f"overrides are key=value, got {arg!r}" + (f"; did you mean {keys[0]}=...?" if keys else
                             "; the flags are --help and --check"))
        if "=" not in arg or arg.startswith("="):
            raise ValueError(f"overrides are key=value, got {arg!r}; keys: {', '.join(flat_keys(cfg))}")
        key, value = arg.split("=", 1)
        given.setdefault(key, []).append(arg)
        items = value.strip("[]").split(",") if value.startswith("[") else [value]
        known = OmegaConf.select(cfg, key, default=_ABSENT)  # unknown keys and sections get their own message
        read = [item.strip() for item in items if item.strip().lower() in YAML_BOOLEANS]
        if read and known is not _ABSENT and not isinstance(known, DictConfig):
            raise ValueError(f"{arg}: YAML reads {', '.join(read)} as a boolean; write true or false" +
                             (f", or quote a string ({key}='{value}')" if not value.startswith("[") else ""))
    twice = next((args for args in given.values() if len(args) > 1), None)
    if twice is not None:  # OmegaConf would keep the last without a word
        raise ValueError(f"{twice[0].split('=', 1)[0]} given {len(twice)} times ({' '.join(twice)}): give each key once")
    try:
        return OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(argv)))
    except ConfigKeyError as err:
        key = next((k for k in given if k == err.full_key or k.startswith(f"{err.full_key}.")), err.full_key)
        raise ValueError(_unknown_key(cfg, key)) from None
    except OmegaConfBaseException as err:
        raise ValueError(_bad_value(cfg, argv, err)) from None


def _unknown_key(cfg: DictConfig, key: str) -> str:
    """One line for an unknown key: the keys it is closest to when some are close (a typo), else
    every key."""
    keys = flat_keys(cfg, wildcards=True)
    close = difflib.get_close_matches(key, keys, n=3, cutoff=0.75)
    if close:
        return f"unknown override key {key!r}; did you mean {' or '.join(close)}? (every key: the recipe's --help)"
    return f"unknown override key {key!r}; allowed keys: {', '.join(keys)}"


def _bad_value(cfg: DictConfig, argv: Sequence[str], err: OmegaConfBaseException) -> str:
    """One line for an override OmegaConf refused: the key, the value given, what the key takes."""
    key = err.full_key
    if key is None:  # a whole section given one value (``optim=3``)
        sections = [arg.split("=", 1)[0] for arg in argv if isinstance(OmegaConf.select(cfg, arg.split("=", 1)[0]), DictConfig)]
        if sections:
            return f"{sections[0]} is a section of keys, not a value: give {sections[0]}.KEY=VALUE (its keys: " \
                   f"{', '.join(k for k in flat_keys(cfg) if k.startswith(sections[0] + '.'))})"
        return f"bad override value: {str(err.msg).splitlines()[0]}"
    given = next((arg.split("=", 1)[1] for arg in argv if arg.split("=", 1)[0] == key), None)
    default = OmegaConf.select(cfg, key)
    if isinstance(default, ListConfig):
        return f"bad override value for {key!r}: {key} is a list, written in brackets ({key}=[a,b]); got {given!r}"
    kind = {"int": "an integer", "float": "a number", "bool": "true or false", "str": "a string"}.get(
        type(default).__name__, f"a {type(default).__name__}")
    return f"bad override value for {key!r}: {given!r} is not {kind} (default {default!r})" \
        if default is not None else f"bad override value for {key!r}: {str(err.msg).splitlines()[0]}"


def field_docs(cls, prefix: str = "") -> dict[str, str]:
    """The trailing ``# comment`` of each field of a dataclass config, by dotted key (nested
    dataclasses included; a subclass's field keeps its base's comment unless it has its own)."""
    comments: dict[str, str] = {}
    names = {f.name for f in dataclasses.fields(cls)}
    for klass in reversed([k for k in cls.__mro__ if dataclasses.is_dataclass(k)]):  # the subclass's last
        try:
            source = inspect.getsource(klass)
        except (OSError, TypeError):  # no source file (a dataclass made at run time): no comments
            continue
        line_name: dict[int, str] = {}
        for token in tokenize.generate_tokens(io.StringIO(source).readline):
            row = token.start[0]
            if token.type == tokenize.NAME and token.string in names and row not in line_name and token.start[1] == 4:
                line_name[row] = token.string
            elif token.type == tokenize.COMMENT and row in line_name:
                comments[line_name[row]] = token.string.lstrip("#").strip()
    docs = {}
    for f in dataclasses.fields(cls):
        factory = f.default_factory if f.default_factory is not dataclasses.MISSING else None
        if factory is not None and dataclasses.is_dataclass(factory):
            docs.update(field_docs(factory, f"{prefix}{f.name}."))
        else:
            docs[f"{prefix}{f.name}"] = comments.get(f.name, "")
    return docs


def config_help(defaults) -> str:
    """Every key of a dataclass config with its default and its doc line, for ``--help``."""
    cfg = OmegaConf.structured(defaults)
    docs = field_docs(defaults)
    keys = flat_keys(cfg, wildcards=True)
    example = next((key for key in keys if "." in key and not key.endswith(".*")), keys[0] if keys else "seed")
    lines = [f"Overrides are key=value (for example {example}={'null' if (v := OmegaConf.select(cfg, example)) is None else v}); "
             "--check runs every check and writes nothing. Keys, defaults and meaning:", ""]
    # As one would type it: null, not Python's None; a section that takes any key as section.*
    shown = {key: key if key.endswith(".*") else
             f"{key}={'null' if (value := OmegaConf.select(cfg, key)) is None else repr(value)}" for key in keys}
    width = max(len(text) for text in shown.values())
    open_prefixes = [key.removesuffix("*") for key in keys if key.endswith(".*")]
    for key in keys:
        doc = docs.get(key.removesuffix(".*"), "")
        if not doc and any(key.startswith(prefix) for prefix in open_prefixes):  # a default of a pass-on section
            doc = f"see {next(p for p in open_prefixes if key.startswith(p))}*"
        lines.append(f"  {shown[key]:<{width}}  {doc}".rstrip())
    return "\n".join(lines)


def check_counts(cfg: DictConfig, keys: Sequence[str]) -> None:
    """Raise naming the first of ``keys`` (dotted) whose value is below 1."""
    for key in keys:
        value = OmegaConf.select(cfg, key)
        if value < 1:
            raise ValueError(f"{key}={value}: must be at least 1")


def check_extra(extra: Sequence[str], reserved: Sequence[str], name: str = "extra") -> None:
    """Refuse the overrides of ``extra`` (a study's, passed on to each run) that set a key the study
    sets itself (``reserved``: keys, or sections ending in ``.``): the run would get the key twice
    (and refuse it), and the study's own keys name its folders and its table."""
    taken = [arg for arg in extra if arg.split("=", 1)[0] in reserved or arg.startswith(tuple(k for k in reserved if k.endswith(".")))]
    if taken:
        raise ValueError(f"{name}={list(extra)} sets {', '.join(a.split('=', 1)[0] for a in taken)}, which the study sets "
                         f"itself for each run ({', '.join(reserved)}); use the study's own keys")


def check_all(checks: Sequence[tuple[bool, str]]) -> None:
    """Raise the message of the first check that failed (``(ok, message)`` pairs)."""
    for ok, message in checks:
        if not ok:
            raise ValueError(message)


def ppo_checks(cfg: DictConfig) -> list[tuple[bool, str]]:
    """The checks every PPO recipe's config shares: whole batches of whole minibatches, a discount
    and GAE lambda in range, positive scales and rates."""
    batch, target_kl = cfg.collector.frames_per_batch, OmegaConf.select(cfg, "optim.target_kl")
    return [
        (cfg.collector.total_frames >= batch,
         f"collector.total_frames={cfg.collector.total_frames}: must be at least one batch (collector.frames_per_batch={batch})"),
        (batch % cfg.env.num_envs == 0,
         f"collector.frames_per_batch ({batch}) must be a multiple of env.num_envs ({cfg.env.num_envs})"),
        (batch % cfg.optim.minibatch_size == 0,
         f"collector.frames_per_batch ({batch}) must be a multiple of optim.minibatch_size ({cfg.optim.minibatch_size})"),
        (cfg.loss.reward_scale > 0, f"loss.reward_scale={cfg.loss.reward_scale}: must be positive"),
        (0 < cfg.loss.gamma <= 1 and 0 <= cfg.loss.gae_lambda <= 1,
         f"loss.gamma={cfg.loss.gamma} must be in (0, 1] and loss.gae_lambda={cfg.loss.gae_lambda} in [0, 1]"),
        *((OmegaConf.select(cfg, key) > 0, f"{key}={OmegaConf.select(cfg, key)}: must be positive")
          for key in ("loss.clip_epsilon", "optim.lr", "optim.max_grad_norm")),
        (target_kl is None or target_kl >= 0, f"optim.target_kl={target_kl}: 0 (off) or more"),
    ]
