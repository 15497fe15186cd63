"""Environments of the study: batched numpy dynamics, PettingZoo faces and scripted opponents.

One place describes each env: ``EnvDescription`` (after PettingZoo's and the paper's notion of an
environment's description: its observation, the agents' action spaces, the episode length, the opponents,
the d2 estimator and the learner that fit its actions, the study defaults). Push, Keep and Football are
registered in ``mpr_ros.envs.builtin``; a user's env registers from its own module with ``register`` and is
then found by ``env_spec(name)`` like the three:

    from mpr_ros.envs import EnvDescription, register, env_spec
    register(dataclasses.replace(env_spec("push"), name="my_push"))

A description's contract also travels as data, its spec: ``spec_dict(description, opponents)`` is a
JSON-able dict (version, name, obs_labels, the two action spaces, episode_length, learner, the run's opponent
labels) that bags (the bridge's latched env_spec topic) and checkpoints (metadata 'spec') carry;
``check_spec`` validates one strictly (SpecError naming the field); ``description_from_spec`` builds an
EnvDescription from it with no env code (no simulator, no study; d2 by action type); ``resolve_spec``
prefers the registered description of the same identity (``spec_identity``).

This module imports nothing of mpr_ros beyond itself, so every module may import it (the env modules, the
shooter pool and the study among them); the built-in descriptions are loaded on the first lookup.
"""
from __future__ import annotations

import importlib
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np


@dataclass(frozen=True)
class Discrete:
    """Actions 0..n-1 (gymnasium's Discrete(n)); ``names`` optionally names them (a checkpoint's
    action_labels must then equal them)."""

    n: int
    names: tuple[str, ...] = ()

    @property
    def discrete(self) -> bool:
        return True

    @property
    def size(self) -> int:
        """Values of one action in a message: one int."""
        return 1

    def message_labels(self, prefix: str = "") -> tuple[str, ...]:
        return (f"{prefix}action",)


@dataclass(frozen=True)
class Box:
    """Continuous actions: one float per label within [low, high] (gymnasium's
    Box(low, high, (len(labels),))); low and high are one bound for every value, or one per label."""

    labels: tuple[str, ...]
    low: float | tuple[float, ...]
    high: float | tuple[float, ...]

    def __post_init__(self):
        for what, bound in (("low", self.low), ("high", self.high)):
            if isinstance(bound, tuple) and len(bound) != len(self.labels):
                raise ValueError(f"Box {what} has {len(bound)} bounds for {len(self.labels)} labels "
                                 f"{self.labels}; expected one bound, or one per label")

    @property
    def discrete(self) -> bool:
        return False

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high), each one float64 per label."""
        n = len(self.labels)
        return (np.broadcast_to(np.asarray(self.low, np.float64), (n,)),
                np.broadcast_to(np.asarray(self.high, np.float64), (n,)))

    def bounds_text(self) -> str:
        """'[-2, 2]' for one bound, '[0, 1] x [-1, 1]' per label."""
        if not isinstance(self.low, tuple) and not isinstance(self.high, tuple):
            return f"[{self.low:g}, {self.high:g}]"
        return " x ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(*self.bounds()))

    @property
    def size(self) -> int:
        return len(self.labels)

    def message_labels(self, prefix: str = "") -> tuple[str, ...]:
        return tuple(prefix + label for label in self.labels)


def _resolve(target: str | Callable) -> Callable:
    """A callable, or one named by import path 'package.module:function'."""
    if callable(target):
        return target
    module, _, name = str(target).partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class EnvDescription:
    """What mpr_ros knows about an env: the graph's message labels, the agents' action spaces, the opponents,
    the d2 estimator and the learner, the study's defaults and code path."""

    name: str
    obs_labels: tuple[str, ...]
    """Labels of the ego's observation values (the observation message)."""
    action_space: Discrete | Box
    """The ego's actions."""
    opponent_action_space: Discrete | Box
    """The opponent's actions."""
    episode_length: int | None
    """Steps of one episode with the default config; None for episodes of no fixed length."""
    train_opponents: tuple
    """The paper's training set (Push: thresholds d; Keep: (angle, distance, force) triples; Football: shooter
    ids of the pool)."""
    test_opponents: tuple
    """The unseen test set (Push: (0.5,); Keep: () for a new random opponent per episode from the paper's
    test ranges; Football: shooter ids 3..9)."""
    parse_opponents: Callable[[str | Sequence], tuple]
    """'train', 'test' or an opponent spec (a string or a sequence) -> opponents; ValueError names what is
    malformed."""
    d2: Callable[..., Any]
    """The d2 estimator that fits the env's joint actions (mpr_ros.distance): kl_d2_matrix over joint-action
    tables for discrete actions, sw_d2_matrix over (a, a_o) samples for continuous ones."""
    learner: str
    """'dqn' or 'ppo': the methods that run on the env (mpr_ros.methods)."""
    train_run: str | Callable
    """The study's code path for one run: a callable (cfg, method, seed, out, progress) -> result, or its
    import path 'module:function'."""
    simulator: str | Callable | None = None
    """The core a Simulation steps (mpr_ros.simulation): a class (description, opponents, seed, config, pool)
    with opponents, episode_length, dt, reset(opponent), step(action, opponent, opponent_obs), close() and,
    for an empty opponent set, new_opponent(rng); or its import path 'module:Class'."""
    study_defaults: Mapping[str, Any] = field(default_factory=dict)
    """StudyConfig settings of the env's study (besides the dataclass defaults, which are Push's)."""
    study_presets: Mapping[str, Mapping[str, Any]] = field(
        default_factory=lambda: {"demo": {}, "paper": {}})
    """The study's --preset choices: settings on top of study_defaults."""
    validate_study: Callable[[Any], None] = lambda cfg: None
    """Env-specific checks of a StudyConfig (its opponents); ValueError names what is wrong."""
    study_opponents_from_args: Callable[[str | None, str | None], dict] = lambda train, test: {}
    """The study's --train-opponents and --test-opponent, parsed into StudyConfig settings."""
    opponent_label: Callable[[Any], str] = str
    """How the study's pictures name one opponent."""
    test_label: Callable[[Any], str] = lambda cfg: f"test opponent {cfg.test_opponent}"
    """How the study's learning curve names its test opponent(s) (from the StudyConfig)."""
    plots: tuple[str, ...] = ()
    """Functions of mpr_ros.plots the study draws after the learning curves, in order; the last one's
    result (opponent distances) goes into mds_distances.json."""
    shipped_checkpoint: Any = None
    """The checkpoint the package ships for the env (a Path), or None: the graph then needs --checkpoint."""
    takes_pool: bool = False
    """Whether the env's opponents come from a pool folder (Football's shooters)."""
    torch_threads: int | None = None
    """Threads torch runs on in the simulator bridge (Football: 1, as the in-process reference); None
    leaves torch's default."""
    require_installed: Callable[[], Any] = lambda: None
    """Raises ImportError (naming the install command) when the env's optional extra is missing (Football:
    gfootball); the graph's launcher calls it before starting nodes."""
    title: str = ""
    """The env's name in messages ('' : the name, capitalized)."""
    ego_role: str = "ego"
    """What the ego is called in messages (Football: the goalkeeper)."""

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"an env's name must be a non-empty string, got {self.name!r}")
        if self.learner not in ("dqn", "ppo"):
            raise ValueError(f"env {self.name!r}: learner must be 'dqn' or 'ppo', got {self.learner!r}")
        for what, space in (("action_space", self.action_space),
                            ("opponent_action_space", self.opponent_action_space)):
            if not isinstance(space, (Discrete, Box)):
                raise ValueError(f"env {self.name!r}: {what} must be a Discrete or a Box, got {space!r}")

    @property
    def display_name(self) -> str:
        return self.title or self.name.capitalize()

    @property
    def discrete(self) -> bool:
        """Whether the ego's actions are discrete."""
        return self.action_space.discrete

    @property
    def action_labels(self) -> tuple[str, ...]:
        """Labels of the action message's values (one discrete action: ("action",))."""
        return self.action_space.message_labels()

    @property
    def joint_action_labels(self) -> tuple[str, ...]:
        """Labels of the joint action message: the ego's values, then the opponent's."""
        return (self.action_space.message_labels("ego_")
                + self.opponent_action_space.message_labels("opponent_"))

    @property
    def num_actions(self) -> int:
        """Discrete actions of the ego; 0 for continuous actions."""
        return self.action_space.n if self.action_space.discrete else 0

    @property
    def opponent_num_actions(self) -> int | None:
        """Discrete actions of the opponent when they differ from the ego's (Football: 11 shooter actions)."""
        space = self.opponent_action_space
        return space.n if space.discrete and space.n != self.num_actions else None

    @property
    def action_bound(self) -> float | None:
        """Continuous actions: the bound of each of the ego's action values; None for discrete actions."""
        return None if self.action_space.discrete else self.action_space.high

    def resolve_simulator(self) -> Callable:
        """The class of the env's Simulation core (simulator, imported when named by path)."""
        return _resolve(self.simulator)

    def resolve_train_run(self) -> Callable:
        """The study's function for one run of this env (train_run, imported when named by path)."""
        return _resolve(self.train_run)


_REGISTRY: dict[str, EnvDescription] = {}
_builtins_loaded = False


def _registry() -> dict[str, EnvDescription]:
    global _builtins_loaded
    if not _builtins_loaded:
        _builtins_loaded = True
        try:
            importlib.import_module("mpr_ros.envs.builtin")  # registers push, keep and football
        except BaseException:
            _builtins_loaded = False
            raise
    return _REGISTRY


def register(description: EnvDescription) -> EnvDescription:
    """Make ``description`` known under its name (from any module, without editing mpr_ros). Registering
    the same description again is a no-op; another one under a taken name is refused."""
    if not isinstance(description, EnvDescription):
        raise TypeError(f"register takes an EnvDescription, got {type(description).__name__}")
    registry = _registry()
    held = registry.get(description.name)
    if held is not None and held is not description and held != description:
        raise ValueError(f"env {description.name!r} is registered already (registered: "
                         f"{', '.join(registry)}); choose another name")
    registry[description.name] = description
    return description


def env_names() -> tuple[str, ...]:
    """Names of the registered envs, in registration order (push, keep, football first)."""
    return tuple(_registry())


def env_spec(env: str) -> EnvDescription:
    """The registered description of ``env``; ValueError naming the registered envs for any other name."""
    registry = _registry()
    try:
        return registry[env]
    except (KeyError, TypeError):
        raise ValueError(f"unknown env {env!r}; expected one of {', '.join(registry)}") from None


# --- the spec: a description as data ---------------------------------------------------------------

SPEC_VERSION = 1
"""Version of the spec dict; a spec of another version is refused (its fields may mean other things)."""
SPEC_FIELDS = ("version", "name", "obs_labels", "action_space", "opponent_action_space", "episode_length",
               "learner", "opponents")
IDENTITY_FIELDS = ("name", "obs_labels", "action_space", "opponent_action_space", "learner")
"""What makes two specs the same env for phi: what it reads, the joint actions d2 is estimated from and
the learner whose phi it is. A run's opponents and its episode length may differ between bags of one env."""


class SpecError(ValueError):
    """A spec dict that is not one: names the field and what was expected."""


def _space_dict(space: Discrete | Box) -> dict:
    if space.discrete:
        return {"kind": "discrete", "n": int(space.n), "names": list(space.names)}
    return {"kind": "box", "labels": list(space.labels), "low": _bound_data(space.low),
            "high": _bound_data(space.high)}


def _bound_data(bound) -> float | list[float]:
    """A Box bound as JSON: one number, or one per label (as the Box holds it)."""
    return [float(b) for b in bound] if isinstance(bound, (tuple, list)) else float(bound)


def spec_dict(description: EnvDescription, opponents: Sequence[str] | None = None) -> dict:
    """The contract of ``description`` as a JSON-able dict (SPEC_FIELDS): what a bag, a checkpoint or the
    ``env_spec`` topic carries so that readers need no env code. ``opponents``: the labels of the run's
    opponents, each once (default: the description's training opponents, labelled as it labels them)."""
    if opponents is None:
        opponents = [description.opponent_label(o) for o in description.train_opponents]
    return {"version": SPEC_VERSION, "name": description.name, "obs_labels": list(description.obs_labels),
            "action_space": _space_dict(description.action_space),
            "opponent_action_space": _space_dict(description.opponent_action_space),
            "episode_length": None if description.episode_length is None else int(description.episode_length),
            "learner": description.learner, "opponents": list(dict.fromkeys(map(str, opponents)))}


def spec_identity(spec: Mapping) -> dict:
    """The IDENTITY_FIELDS of a spec dict: equal for two specs of the same env."""
    return {k: spec[k] for k in IDENTITY_FIELDS}


def _space_text(space: Mapping) -> str:
    if space["kind"] == "discrete":
        return f"Discrete({space['n']})"
    box = Box(tuple(space["labels"]), *_bounds(space))
    return f"Box({', '.join(box.labels)} in {box.bounds_text()})"


def describe_spec(spec: Mapping) -> str:
    """One line naming a spec for messages: name, observation labels, the two action spaces, learner."""
    return (f"{spec['name']!r} (obs {', '.join(spec['obs_labels'])}; ego {_space_text(spec['action_space'])}"
            f", opponent {_space_text(spec['opponent_action_space'])}; {spec['learner']})")


def _fail(field_name: str, expected: str, got) -> SpecError:
    return SpecError(f"env spec: {field_name} must be {expected}, got {got!r}")


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_number(x) -> bool:
    return (_is_int(x) or isinstance(x, float)) and math.isfinite(x)


def _labels(value, field_name: str, allow_empty: bool = False) -> tuple[str, ...]:
    """Labels as the topic contract carries them: unique non-empty strings without commas or surrounding
    spaces, none of them 'episode' or 'step' (the per-step messages' id labels)."""
    expected = ("a list of unique non-empty strings without commas or surrounding spaces (not 'episode' "
                "or 'step')")
    if not isinstance(value, (list, tuple)) or (not value and not allow_empty):
        raise _fail(field_name, expected, value)
    for label in value:
        if (not isinstance(label, str) or not label or "," in label or label != label.strip()
                or label in ("episode", "step")):
            raise _fail(f"{field_name}[{list(value).index(label)}]", expected, label)
    if len(set(value)) != len(value):
        raise _fail(field_name, "unique labels", value)
    return tuple(value)


def _bound(value, field_name: str, size: int) -> float | tuple[float, ...]:
    """A Box bound: a number (every label's), or a list of one number per label."""
    if _is_number(value):
        return float(value)
    if isinstance(value, (list, tuple)) and len(value) == size and all(map(_is_number, value)):
        return tuple(float(v) for v in value)
    raise _fail(field_name, f"a finite number or a list of {size} finite numbers (one per label)", value)


def _bounds(space: Mapping) -> tuple:
    return (tuple(space["low"]) if isinstance(space["low"], list) else space["low"],
            tuple(space["high"]) if isinstance(space["high"], list) else space["high"])


def _space(value, field_name: str) -> Discrete | Box:
    if not isinstance(value, Mapping) or value.get("kind") not in ("discrete", "box"):
        raise _fail(field_name, "an object with kind 'discrete' (n, names) or 'box' (labels, low, high)",
                    value)
    keys = {"kind", "n", "names"} if value["kind"] == "discrete" else {"kind", "labels", "low", "high"}
    _exact_keys(value, keys, field_name)
    if value["kind"] == "discrete":
        n = value["n"]
        if not _is_int(n) or n < 1:
            raise _fail(f"{field_name}.n", "an integer >= 1", n)
        names = _labels(value["names"], f"{field_name}.names", allow_empty=True)
        if names and len(names) != n:
            raise _fail(f"{field_name}.names", f"empty or {n} names (one per action)", value["names"])
        return Discrete(n, names)
    labels = _labels(value["labels"], f"{field_name}.labels")
    low = _bound(value["low"], f"{field_name}.low", len(labels))
    high = _bound(value["high"], f"{field_name}.high", len(labels))
    box = Box(labels, low, high)
    lows, highs = box.bounds()
    if not np.all(lows < highs):
        raise _fail(f"{field_name}.low/high", "low < high for every label",
                    [_bound_data(low), _bound_data(high)])
    return box


def _exact_keys(value: Mapping, keys: set, where: str) -> None:
    missing, unknown = sorted(keys - set(value)), sorted(set(value) - keys)
    if missing:
        raise SpecError(f"env spec: {where} lacks field(s) {missing}; expected {sorted(keys)}")
    if unknown:
        raise SpecError(f"env spec: {where} has unknown field(s) {unknown}; expected {sorted(keys)}")


def check_spec(spec) -> dict:
    """The spec dict, checked field by field (SpecError naming the field and what was expected), with
    tuples as lists and a Box's bounds as numbers: what spec_dict would write for it."""
    if not isinstance(spec, Mapping):
        raise SpecError(f"env spec must be a JSON object of the fields {list(SPEC_FIELDS)}, got "
                        f"{type(spec).__name__}")
    if "version" in spec and spec["version"] != SPEC_VERSION:
        raise _fail("version", f"{SPEC_VERSION} (this mpr_ros reads spec version {SPEC_VERSION})",
                    spec["version"])
    _exact_keys(spec, set(SPEC_FIELDS), "the spec")
    name = spec["name"]
    if not isinstance(name, str) or not name.strip() or name != name.strip():
        raise _fail("name", "a non-empty string without surrounding spaces", name)
    obs_labels = _labels(spec["obs_labels"], "obs_labels")
    ego = _space(spec["action_space"], "action_space")
    opponent = _space(spec["opponent_action_space"], "opponent_action_space")
    length = spec["episode_length"]
    if length is not None and (not _is_int(length) or length < 1):
        raise _fail("episode_length", "an integer >= 1 or null (episodes of no fixed length)", length)
    learner = spec["learner"]
    if learner not in ("dqn", "ppo"):
        raise _fail("learner", "'dqn' or 'ppo'", learner)
    if learner == "dqn" and not ego.discrete:
        raise _fail("learner", "'ppo' for continuous ego actions (a DQN picks among discrete actions)",
                    learner)
    opponents = spec["opponents"]
    # opponent labels travel as event values, not as layout labels: commas are theirs (Keep's triples)
    if (not isinstance(opponents, (list, tuple)) or len(set(map(str, opponents))) != len(opponents)
            or not all(isinstance(o, str) and o.strip() == o and o for o in opponents)):
        raise _fail("opponents", "a list of unique non-empty strings without surrounding spaces (the "
                                 "run's opponent labels)", opponents)
    return {"version": SPEC_VERSION, "name": name, "obs_labels": list(obs_labels),
            "action_space": _space_dict(ego), "opponent_action_space": _space_dict(opponent),
            "episode_length": length, "learner": learner, "opponents": list(opponents)}


def _spec_opponent_parser(labels: tuple[str, ...]) -> Callable[[str | Sequence], tuple]:
    def parse(opponents: str | Sequence) -> tuple:
        if isinstance(opponents, str):
            if opponents.strip() == "train":
                return labels
            opponents = [x.strip() for x in opponents.split(",") if x.strip()]
        out = tuple(str(x) for x in opponents)
        if not out:
            raise ValueError("opponents must name at least one opponent label")
        return out
    return parse


def _no_study(name: str) -> Callable:
    def train_run(*args, **kwargs):
        raise ValueError(f"env {name!r} is known from its spec only (a bag's or a checkpoint's): it has no "
                         f"simulator and no study; register its EnvDescription to run one")
    return train_run


def description_from_spec(spec) -> EnvDescription:
    """An EnvDescription built from a spec dict alone, with no env code: its labels, spaces, episode length
    and learner; the spec's opponents as its training opponents (labelled by themselves); the d2 estimator
    of its action type (kl_d2_matrix over joint-action tables when both agents act discretely,
    sw_d2_matrix over (a, a_o) samples otherwise). No simulator, no study. SpecError for a malformed spec."""
    # imported here, not at the top: this module imports nothing of mpr_ros at load (module docstring)
    from mpr_ros.distance import kl_d2_matrix, sw_d2_matrix

    spec = check_spec(spec)
    ego = _space(spec["action_space"], "action_space")
    opponent = _space(spec["opponent_action_space"], "opponent_action_space")
    labels = tuple(spec["opponents"])
    return EnvDescription(
        name=spec["name"], obs_labels=tuple(spec["obs_labels"]), action_space=ego,
        opponent_action_space=opponent, episode_length=spec["episode_length"], train_opponents=labels,
        test_opponents=(), parse_opponents=_spec_opponent_parser(labels),
        d2=kl_d2_matrix if ego.discrete and opponent.discrete else sw_d2_matrix, learner=spec["learner"],
        train_run=_no_study(spec["name"]), title=spec["name"])


def resolve_spec(spec) -> EnvDescription:
    """The description of a spec dict: the registered one of its name when that has the same identity
    (spec_identity: its study, opponents and shipped checkpoint come with it), otherwise
    description_from_spec(spec)."""
    spec = check_spec(spec)
    held = _registry().get(spec["name"])
    if held is not None and spec_identity(spec_dict(held)) == spec_identity(spec):
        return held
    return description_from_spec(spec)


def checkpoint_spec(metadata: Mapping, where: str = "checkpoint") -> dict:
    """The spec dict a checkpoint's metadata carries ('spec'), or, for a checkpoint written before specs
    travelled (the shipped Push one), its registered env's with the checkpoint's opponent labels."""
    if metadata.get("spec") is not None:
        try:
            return check_spec(metadata["spec"])
        except SpecError as e:
            raise SpecError(f"{where}: {e}") from None
    if "env" not in metadata:
        raise SpecError(f"{where} carries neither a spec nor an env name")
    try:
        description = env_spec(metadata["env"])
    except ValueError as e:
        raise SpecError(f"{where} carries no spec and its env is not registered: {e}") from None
    return spec_dict(description, metadata.get("opponents"))


__all__ = ["Box", "Discrete", "EnvDescription", "SPEC_VERSION", "SpecError", "check_spec", "checkpoint_spec",
           "describe_spec", "description_from_spec", "env_names", "env_spec", "register", "resolve_spec",
           "spec_dict", "spec_identity"]
