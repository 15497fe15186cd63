"""The study's config: everything that decides a study's results, with each env's defaults and presets, and
the settings that change it, from a file (``--config``) or the command line, checked key by key."""
from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

from mpr_ros.envs import env_names, env_spec, push
from mpr_ros.learners.dqn import DQNConfig
from mpr_ros.learners.ppo import PPOConfig
from mpr_ros.methods import get_method
from mpr_ros.representation import PhiConfig


@dataclass(frozen=True)
class StudyConfig:
    """Everything that decides a study's results (the number of workers does not).

    The defaults are Push's; ``StudyConfig.for_env("keep")`` starts from Keep's (the study_defaults of its
    EnvDescription, mpr_ros.envs).
    """

    env: str = "push"
    """Environment: a registered env (mpr_ros.envs.env_names())."""
    methods: tuple[str, ...] = ("dqn", "dqn+mpr-nors", "dqn+mpr-rs", "dpiqn", "dqn+triplet")
    """Methods to run, by their paper names."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """One run per method and seed (paper: 5 seeds)."""
    train_opponents: tuple = push.TRAIN_THRESHOLDS
    """Training set (paper): defender thresholds d (Push), puller triples (angle, distance, force) (Keep),
    pool shooter ids (Football)."""
    test_opponent: float | tuple[float, float, float] | int | None = push.TEST_THRESHOLD
    """The unseen test opponent (paper): its d (Push); on Keep None, a new random opponent per test episode
    from the paper's ranges, or one fixed triple; on Football None, the test shooters in turn, or one id."""
    unseen_opponents: tuple = ()
    """Keep: the unseen opponents of the representation picture besides the training ones (paper).
    Football: the test shooters."""
    total_steps: int = 50_000
    """Env steps of training per run (ego transitions)."""
    num_envs: int = 8
    """Episodes collected per iteration, one per env (Keep: PPO's collection, 64 in the paper)."""
    test_every: int = 1000
    """Env steps between tests (paper)."""
    test_episodes: int = 10
    """Episodes per test against the test opponent, greedy ego."""
    moving_average: int = 20
    """Tests averaged into one point of the curve (paper)."""
    num_sample: int = 200
    """Episodes per training opponent when estimating the joint-action tables (paper)."""
    resample_every: int = 10_000
    """MPR-RS: env steps between re-estimates of d2."""
    mds_episodes: int = 10
    """Episodes per opponent whose last 10 representations go into the MDS picture."""
    normalize_d2: bool = False
    """Divide d2 by its largest entry before fitting phi (not in the paper)."""
    defender_start: str = push.PushConfig.defender_start
    """Push: where the defender starts; PushConfig declares and checks it ("uniform": MPE's spawn, the
    ablation)."""
    num_projections: int = 100
    """Keep: random projections of the sliced Wasserstein estimate of d2."""
    pool: str = ""
    """Football: the shooter pool folder ('' = the pool shipped in the package)."""
    dqn: DQNConfig = field(default_factory=DQNConfig)
    """DQN and phi hyperparameters (Push)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO and phi hyperparameters (Keep)."""

    @classmethod
    def for_env(cls, env: str, **settings) -> StudyConfig:
        """A config with the defaults of ``env``, then ``settings``."""
        base = env_spec(env).study_defaults
        return cls(**{**base, "env": env, **settings})

    def validate(self) -> None:
        description = env_spec(self.env)
        if not self.methods:
            raise ValueError("no methods given")
        for m in self.methods:
            if get_method(m).learner != description.learner:
                raise ValueError(f"method {m!r} does not run on {self.env} (it takes "
                                 f"{description.learner} methods)")
        if len(set(self.methods)) != len(self.methods) or len(set(self.seeds)) != len(self.seeds):
            raise ValueError("methods and seeds must not repeat")
        if not self.seeds or any(s < 0 for s in self.seeds):
            raise ValueError(f"seeds must be non-negative integers, got {self.seeds}")
        if len(self.train_opponents) < 2:
            raise ValueError("the training set needs at least 2 opponents for d2 to mean anything")
        description.validate_study(self)
        positive = {"num_envs": self.num_envs, "test_every": self.test_every,
                    "test_episodes": self.test_episodes, "moving_average": self.moving_average,
                    "num_sample": self.num_sample, "resample_every": self.resample_every,
                    "mds_episodes": self.mds_episodes, "num_projections": self.num_projections}
        for name, value in positive.items():
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if self.total_steps < self.test_every:
            raise ValueError(f"total_steps ({self.total_steps}) must be at least test_every "
                             f"({self.test_every}) so that the run is tested at least once")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.update(dqn=self.dqn.to_dict(), ppo=self.ppo.to_dict())
        return json.loads(json.dumps(d))

    @classmethod
    def from_dict(cls, d: dict) -> StudyConfig:
        d = dict(d)
        d["dqn"] = DQNConfig.from_dict(d.get("dqn", {}))
        if "ppo" in d:
            d["ppo"] = PPOConfig.from_dict(d["ppo"])
        else:  # the env's default (Football's is Appendix D's), PPOConfig() for an env not registered here
            try:
                d["ppo"] = env_spec(d.get("env", "push")).study_defaults.get("ppo", PPOConfig())
            except ValueError:
                d["ppo"] = PPOConfig()
        for key in ("methods", "seeds"):
            if key in d:
                d[key] = tuple(d[key])
        for key in ("train_opponents", "unseen_opponents"):
            if key in d:  # JSON lists back to tuples; Keep's triples too
                d[key] = tuple(tuple(x) if isinstance(x, list) else x for x in d[key])
        if isinstance(d.get("test_opponent"), list):
            d["test_opponent"] = tuple(d["test_opponent"])
        return cls(**d)


def preset_names() -> tuple[str, ...]:
    """The study's --preset choices: every registered env's (demo and paper for the three)."""
    return tuple(sorted({p for name in env_names() for p in env_spec(name).study_presets}))


# --- settings: a file or the command line over a preset ------------------------------------------------

SECTIONS = {"dqn": DQNConfig, "ppo": PPOConfig}
"""StudyConfig's nested configs: their keys are the flat ones of config.json (phi's under PHI_KEYS' names)."""


@dataclass(frozen=True)
class Setting:
    """One key a settings file or flag may set: its type and its field's docstring."""

    hint: Any
    doc: str

    @property
    def metavar(self) -> str:
        """What a flag of this setting takes: INT, FLOAT, TEXT, BOOL, INT,INT,... or YAML."""
        def name(hint):
            inner = _optional(hint)
            if inner is not None:
                return f"{name(inner)}|none"
            args = typing.get_args(hint)
            if typing.get_origin(hint) is tuple and args:
                return f"{name(args[0])},..." if args[-1] is Ellipsis else ",".join(name(a) for a in args)
            return {int: "INT", float: "FLOAT", str: "TEXT", bool: "BOOL"}.get(hint, "YAML")
        return name(self.hint)


def _field_docs(cls) -> dict[str, str]:
    """The attribute docstrings of a dataclass (the string after each field), read from its source."""
    tree = ast.parse(inspect.getsource(cls).lstrip())
    body, docs = tree.body[0].body, {}
    for node, after in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def _fields(cls) -> dict[str, Setting]:
    hints, docs = typing.get_type_hints(cls), _field_docs(cls)
    return {f.name: Setting(hints[f.name], docs.get(f.name, "")) for f in dataclasses.fields(cls)}


def settings_of(section: str = "") -> dict[str, Setting]:
    """The keys of StudyConfig (section "") or of its dqn or ppo section, as config.json has them."""
    if not section:
        return {k: v for k, v in _fields(StudyConfig).items() if k not in SECTIONS}
    cls = SECTIONS[section]
    own = {k: v for k, v in _fields(cls).items() if k != "phi"}
    phi = _fields(PhiConfig)
    return {**own, **{flat: phi[name] for name, flat in cls.PHI_KEYS.items()}}


def _type_name(hint) -> str:
    args = typing.get_args(hint)
    if hint in (int, float, str, bool):
        return {int: "an integer", float: "a number", str: "a string", bool: "true or false"}[hint]
    if typing.get_origin(hint) is tuple and args:
        inner = _type_name(args[0]).removeprefix("an ").removeprefix("a ")
        return (f"a list of {inner}s" if len(args) == 2 and args[1] is Ellipsis
                else f"a list of {len(args)} {inner}s")
    return "a value"


def _optional(hint):
    """X for ``X | None``, else None."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        rest = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(rest) == 1 and len(typing.get_args(hint)) == 2:
            return rest[0]
    return None


def _lists_to_tuples(value):
    if isinstance(value, list):
        return tuple(_lists_to_tuples(v) for v in value)
    return value


def coerce(key: str, value, hint, *, text: bool = False):
    """``value`` as a ``hint``: numbers, strings, booleans and lists of them checked; ``text`` (a flag's
    string) parsed first. A value the env checks itself (opponents) is taken as YAML from text."""
    def bad(expected):
        return ValueError(f"setting {key}: expected {expected}, got {value!r}")

    inner = _optional(hint)
    if inner is not None:
        if value is None or (text and value.strip().lower() in ("none", "null")):
            return None
        return coerce(key, value, inner, text=text)
    if hint is bool:
        if text:
            words = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}
            if value.strip().lower() in words:
                return words[value.strip().lower()]
        elif isinstance(value, bool):
            return value
        raise bad(_type_name(hint))
    if hint in (int, float):
        if text:
            try:
                return hint(value)
            except ValueError:
                raise bad(_type_name(hint)) from None
        if isinstance(value, bool) or not isinstance(value, (int, float) if hint is float else int):
            raise bad(_type_name(hint))
        return hint(value)
    if hint is str:
        if not isinstance(value, str):
            raise bad(_type_name(hint))
        return value
    args = typing.get_args(hint)
    if typing.get_origin(hint) is tuple and args:
        items = [x.strip() for x in value.split(",") if x.strip()] if text else value
        if not isinstance(items, (list, tuple)):
            raise bad(_type_name(hint))
        kinds = [args[0]] * len(items) if args[-1] is Ellipsis else list(args)
        if len(kinds) != len(items):
            raise bad(_type_name(hint))
        return tuple(coerce(key, x, k, text=text) for x, k in zip(items, kinds))
    return _lists_to_tuples(yaml.safe_load(value) if text else value)


def _unknown(key: str, allowed) -> ValueError:
    return ValueError(f"unknown setting {key!r}; expected one of: {', '.join(sorted(allowed))}")


def apply_settings(cfg: StudyConfig, settings: Mapping, *, text: bool = False) -> StudyConfig:
    """``cfg`` with ``settings`` (config.json's shape: StudyConfig's keys, ``dqn`` and ``ppo`` mappings of
    their flat keys or with a nested ``phi``) set; unknown keys and values of the wrong type refused,
    naming the key and what it takes."""
    top, changes = settings_of(), {}
    for key, value in settings.items():
        if key in SECTIONS:
            if not isinstance(value, Mapping):
                raise ValueError(f"setting {key}: expected a mapping of its keys, got {value!r}")
            section, allowed = dict(value), settings_of(key)
            cls = SECTIONS[key]
            nested = section.pop("phi", {})
            if not isinstance(nested, Mapping):
                raise ValueError(f"setting {key}.phi: expected a mapping of phi's keys, got {nested!r}")
            for k, v in nested.items():
                if k not in cls.PHI_KEYS:
                    raise _unknown(f"{key}.phi.{k}", (f"{key}.phi.{n}" for n in cls.PHI_KEYS))
                section[cls.PHI_KEYS[k]] = v
            flat_cfg = getattr(cfg, key).to_dict()
            for k, v in section.items():
                if k not in allowed:
                    raise _unknown(f"{key}.{k}", (f"{key}.{n}" for n in allowed))
                flat_cfg[k] = coerce(f"{key}.{k}", v, allowed[k].hint, text=text)
            changes[key] = cls.from_dict(flat_cfg)
        elif key in top:
            changes[key] = coerce(key, value, top[key].hint, text=text)
        else:
            raise _unknown(key, [*top, *SECTIONS])
    return dataclasses.replace(cfg, **changes)


def load_settings(path: Path) -> dict:
    """A settings file: TOML (.toml) or YAML (.yaml, .yml; .json too, JSON being YAML), a mapping."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ValueError(f"--config {path}: cannot read it ({e.strerror})") from None
    try:
        if path.suffix == ".toml":
            data = tomllib.loads(text)
        elif path.suffix in (".yaml", ".yml", ".json"):
            data = yaml.safe_load(text)
        else:
            raise ValueError(f"--config {path}: expected a .toml, .yaml, .yml or .json file")
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as e:
        raise ValueError(f"--config {path}: not valid {path.suffix[1:].upper()}: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"--config {path}: expected a mapping of settings, got {type(data).__name__}")
    return data
