"""Environments of the study: batched numpy dynamics, PettingZoo faces and scripted opponents.

One place describes each env: ``EnvDescription`` (after PettingZoo's and the paper's notion of an
environment's description: its observation, the agents' action spaces, the episode length, the opponents,
the d2 estimator and the learner that fit its actions, the study defaults). Push, Keep and Football are
registered in ``mpr_ros.envs.builtin``; a user's env registers from its own module with ``register`` and is
then found by ``env_spec(name)`` like the three:

    from mpr_ros.envs import EnvDescription, register, env_spec
    register(dataclasses.replace(env_spec("push"), name="my_push"))

This module imports nothing of mpr_ros beyond itself, so every module may import it (the env modules, the
shooter pool and the study among them); the built-in descriptions are loaded on the first lookup.
"""
from __future__ import annotations

import importlib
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
    trainer_refusal: str | None = None
    """Why the graph's trainer (mpr_graph --train) cannot fit the env; None when it can."""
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


__all__ = ["Box", "Discrete", "EnvDescription", "env_names", "env_spec", "register"]
