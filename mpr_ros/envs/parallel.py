"""Any PettingZoo ParallelEnv as an mpr_ros env: its description from its own spaces, and a Simulation core.

A ``ParallelSetup`` names the env's factory by import path (``mpe2.simple_tag_v3:parallel_env``), its keyword
arguments (JSON), the ego agent and the opponent agent. ``register_parallel(setup)`` builds the env once,
reads its spaces and registers an ``EnvDescription`` under ``setup.name`` (default: the factory's module,
``simple_tag_v3``), so the rest of mpr_ros finds it through ``env_spec``; the description's simulator is the
setup itself, which makes a ``ParallelSimulator``, the core ``Simulation`` steps.

What the topic contract carries, and so what is accepted:
- the ego's observation: a gymnasium Box of at most ``MAX_OBS_VALUES`` values (flattened in C order; the
  labels are ``obs_0 .. obs_{n-1}`` unless given);
- the ego's and the opponent's actions: Discrete(n) (start 0) or a one-dimensional Box with finite bounds.
Anything else (Dict, Tuple, MultiDiscrete, MultiBinary, Text, Graph, Sequence, an image larger than the
limit) is refused with one line naming the agent and the space.

Policies (opponents, the other agents of a many-agent env, the graph's scripted ego) are named by import
path ``package.module:name``. The object named is either a policy, called with one observation and returning
one action, or a factory: a class, or a function whose parameters are all among ``seed`` and
``action_space``, called once per episode with those it names (the seed drawn from the core's generator, the
agent's gymnasium action space) and returning a policy. A policy returns an int for a Discrete action and a
sequence of floats for a Box one.
"""
from __future__ import annotations

import importlib
import inspect
import json
from dataclasses import dataclass, replace
from typing import Any, Callable, Mapping

import numpy as np

from mpr_ros.distance import kl_d2_matrix, sw_d2_matrix
from mpr_ros.envs import Box, Discrete, EnvDescription, env_names, env_spec, register

MAX_OBS_VALUES = 4096
"""Most values of one ego observation the bridge carries (a 64 x 64 grey image); larger images are refused."""
FACTORY_PARAMS = ("seed", "action_space")
"""The parameters by which a policy factory is told from a policy (module docstring)."""
EPISODE_LENGTH_ATTRIBUTES = ("max_cycles", "max_steps", "max_episode_steps")
"""Attributes of the env (or its unwrapped env) that give its episode length (mpe2: max_cycles)."""


def resolve(path: str, what: str) -> Any:
    """The object named by ``path`` ('package.module:name'); ValueError naming ``what`` and the path."""
    if not isinstance(path, str) or path.count(":") != 1 or not all(path.split(":")):
        raise ValueError(f"{what} {path!r} is not an import path; expected 'package.module:name'")
    module_name, name = path.split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise ValueError(f"cannot import {what} {path!r}: {e}") from None
    try:
        return getattr(module, name)
    except AttributeError:
        raise ValueError(f"cannot import {what} {path!r}: module {module_name} has no {name!r}") from None


def is_factory(obj) -> bool:
    """Whether ``obj`` makes policies (a class, or a function of seed and/or action_space only)."""
    if inspect.isclass(obj):
        return True
    try:
        params = inspect.signature(obj).parameters
    except (TypeError, ValueError):
        return False
    return bool(params) and all(p in FACTORY_PARAMS for p in params)


def make_policy(target, seed: int, action_space) -> Callable:
    """The policy ``target`` names: a factory is called with the seed and action space it asks for."""
    if not is_factory(target):
        return target
    try:
        params = inspect.signature(target).parameters
    except (TypeError, ValueError):
        params = {}
    values = {"seed": int(seed), "action_space": action_space}
    return target(**{p: values[p] for p in params if p in values})


def parse_policies(spec, what: str = "opponents") -> tuple[str, ...]:
    """'pkg.mod:a,pkg.mod:b' (or a sequence of import paths) -> the import paths, checked for their form."""
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    paths = tuple(str(x).strip() for x in items if str(x).strip())
    if not paths:
        raise ValueError(f"{what} must name at least one policy by import path 'package.module:name', "
                         f"got {spec!r}")
    for p in paths:
        if p.count(":") != 1 or not all(p.split(":")) or "=" in p:
            raise ValueError(f"{what}: {p!r} is not an import path; expected a comma list of "
                             f"'package.module:name' (got {spec!r})")
    return paths


def parse_others(spec) -> tuple[dict[str, str], str | None]:
    """'adversary_1=pkg.mod:f,adversary_2=pkg.mod:g' -> ({agent: path}, None); an item without '=' is the
    default policy of every other agent not named: 'pkg.mod:f' -> ({}, 'pkg.mod:f'). A mapping is taken as
    {agent: path}."""
    if spec is None or spec == "":
        return {}, None
    if isinstance(spec, Mapping):
        named = {str(k): str(v) for k, v in spec.items()}
        parse_policies(list(named.values()), "others")
        return named, None
    named, default = {}, None
    for item in (x.strip() for x in str(spec).split(",") if x.strip()):
        agent, eq, path = item.rpartition("=")
        agent, path = agent.strip(), path.strip()
        if eq and not agent:
            raise ValueError(f"others: {item!r} names no agent; expected 'agent=package.module:name'")
        parse_policies([path], "others")
        if not eq:
            if default is not None:
                raise ValueError(f"others has two default policies ({default!r}, {path!r}); give one, or "
                                 f"name the agents: 'agent=package.module:name'")
            default = path
        elif agent in named:
            raise ValueError(f"others names agent {agent!r} twice")
        else:
            named[agent] = path
    return named, default


def _space_text(space) -> str:
    return str(space)  # gymnasium's spaces print their kind: Dict(...), MultiDiscrete([2 3])


def _action_space(space, agent: str, labels_prefix: str = "action") -> Discrete | Box:
    """The contract's space for a gymnasium action space; ValueError (one line) for any other space."""
    from gymnasium import spaces

    if isinstance(space, spaces.Discrete):
        if int(space.start) != 0:
            raise ValueError(f"the action space of agent {agent!r} is {_space_text(space)}: a Discrete "
                             f"action must start at 0 (the contract carries actions 0..n-1)")
        return Discrete(int(space.n))
    if isinstance(space, spaces.Box):
        if len(space.shape) != 1:
            raise ValueError(f"the action space of agent {agent!r} is {_space_text(space)}: a Box action "
                             f"must be one-dimensional (shape (k,))")
        low, high = np.asarray(space.low, np.float64), np.asarray(space.high, np.float64)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(f"the action space of agent {agent!r} is {_space_text(space)}: a Box action "
                             f"needs finite bounds")
        labels = tuple(f"{labels_prefix}_{i}" for i in range(space.shape[0]))
        if np.all(low == low[0]) and np.all(high == high[0]):
            return Box(labels, float(low[0]), float(high[0]))
        return Box(labels, tuple(low.tolist()), tuple(high.tolist()))
    raise ValueError(f"the action space of agent {agent!r} is {_space_text(space)}; the topic contract "
                     f"carries Discrete(n) and one-dimensional Box actions only")


def _obs_size(space, agent: str) -> int:
    from gymnasium import spaces

    if not isinstance(space, spaces.Box):
        raise ValueError(f"the observation space of agent {agent!r} is {_space_text(space)}; the topic "
                         f"contract carries Box observations only (flattened, at most {MAX_OBS_VALUES} "
                         f"values)")
    size = int(np.prod(space.shape))
    if size > MAX_OBS_VALUES:
        raise ValueError(f"the observation space of agent {agent!r} is {_space_text(space)}: {size} values, "
                         f"more than the {MAX_OBS_VALUES} an observation message carries")
    return size


@dataclass(frozen=True)
class ParallelSetup:
    """A PettingZoo ParallelEnv for mpr_ros: the factory, its keyword arguments, the ego and the opponent.

    Calling a setup makes the Simulation core of its env (it is the registered description's simulator)."""

    factory: str
    """Import path of a function (or class) returning a ParallelEnv: 'mpe2.simple_tag_v3:parallel_env'."""
    ego: str
    """The agent the graph's ego (agent_node) plays."""
    opponent: str
    """The agent the opponents (one drawn per episode) play."""
    env_kwargs: str = "{}"
    """The factory's keyword arguments: a JSON object ('{"continuous_actions": true}') or pairs
    ('continuous_actions=true,max_cycles=50')."""
    obs_labels: tuple[str, ...] = ()
    """Labels of the ego's observation values; () for obs_0 .. obs_{n-1}."""
    name: str = ""
    """The name the env is registered under; '' for the factory's module (simple_tag_v3)."""
    episode_length: int = 0
    """Steps of an episode; 0 for the env's own (max_cycles, max_steps or max_episode_steps)."""

    @property
    def kwargs(self) -> dict:
        """env_kwargs parsed: a JSON object, or 'key=value,...' pairs whose values are JSON (true, 50, "x")
        or else strings (rcl reads a bare '-p env_kwargs:={...}' as a YAML mapping and refuses it)."""
        text = (self.env_kwargs or "").strip()
        if not text.startswith("{"):
            kwargs = {}
            for item in (x.strip() for x in text.split(",") if x.strip()):
                key, eq, value = item.partition("=")
                if not eq or not key.strip():
                    raise ValueError(f"env_kwargs {self.env_kwargs!r}: {item!r} is not key=value; expected a "
                                     f"JSON object or pairs such as 'continuous_actions=true,max_cycles=50'")
                try:
                    kwargs[key.strip()] = json.loads(value)
                except json.JSONDecodeError:
                    kwargs[key.strip()] = value.strip()
            return kwargs
        try:
            kwargs = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"env_kwargs {self.env_kwargs!r} is not JSON ({e}); expected an object such as "
                             f"'{{\"continuous_actions\": true}}'") from None
        if not isinstance(kwargs, dict):
            raise ValueError(f"env_kwargs must be a JSON object such as '{{\"continuous_actions\": true}}', "
                             f"got {self.env_kwargs!r}")
        return kwargs

    @property
    def env_name(self) -> str:
        return self.name or self.factory.partition(":")[0].rpartition(".")[2]

    def make_env(self):
        """A new instance of the env, checked to be a PettingZoo ParallelEnv."""
        from pettingzoo import ParallelEnv

        factory = resolve(self.factory, "factory")
        kwargs = self.kwargs
        try:
            env = factory(**kwargs)
        except (TypeError, AssertionError, ValueError) as e:
            raise ValueError(f"factory {self.factory} with env_kwargs {kwargs} failed: {e}") from None
        if not isinstance(env, ParallelEnv):
            raise ValueError(f"factory {self.factory} returned a {type(env).__name__}, expected a PettingZoo "
                             f"ParallelEnv (for an AEC env: pettingzoo.utils.conversions.aec_to_parallel)")
        return env

    def __call__(self, spec, opponents, seed: int, config, pool) -> "ParallelSimulator":
        if pool is not None:
            raise ValueError(f"pool is for env 'football', not {spec.name!r}")
        return ParallelSimulator(self, spec, opponents, seed, config)


def _episode_length(env, setup: ParallelSetup) -> int:
    if setup.episode_length:
        if setup.episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {setup.episode_length}")
        return int(setup.episode_length)
    for obj in (env, getattr(env, "unwrapped", env)):
        for attr in EPISODE_LENGTH_ATTRIBUTES:
            value = getattr(obj, attr, None)
            if isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value > 0:
                return int(value)
    raise ValueError(f"env {setup.env_name} has none of the attributes "
                     f"{', '.join(EPISODE_LENGTH_ATTRIBUTES)}; give its episode length (episode_length)")


def _no_study(cfg, method, seed, out, progress=None):
    raise ValueError(f"the study (python -m mpr_ros.study) runs push, keep and football; env {cfg.env!r} is "
                     f"a PettingZoo env for the graph (simulator_bridge -p env:=pettingzoo)")


def describe_parallel(setup: ParallelSetup) -> EnvDescription:
    """The description of the setup's env, from its own spaces (module docstring says what is accepted)."""
    env = setup.make_env()
    try:
        agents = tuple(env.possible_agents)
        for role, agent in (("ego", setup.ego), ("opponent", setup.opponent)):
            if agent not in agents:
                raise ValueError(f"{role} {agent!r} is not an agent of {setup.env_name}; its agents: "
                                 f"{', '.join(agents)}")
        if setup.ego == setup.opponent:
            raise ValueError(f"ego and opponent are both {setup.ego!r}; they must be two agents of "
                             f"{setup.env_name} ({', '.join(agents)})")
        size = _obs_size(env.observation_space(setup.ego), setup.ego)
        action_space = _action_space(env.action_space(setup.ego), setup.ego)
        opponent_space = _action_space(env.action_space(setup.opponent), setup.opponent)
        length = _episode_length(env, setup)
    finally:
        env.close()
    labels = tuple(setup.obs_labels) or tuple(f"obs_{i}" for i in range(size))
    if len(labels) != size:
        raise ValueError(f"obs_labels has {len(labels)} labels, the observation of {setup.ego!r} has {size} "
                         f"values")
    discrete = action_space.discrete and opponent_space.discrete
    return EnvDescription(
        name=setup.env_name, obs_labels=labels, action_space=action_space,
        opponent_action_space=opponent_space, episode_length=length, train_opponents=(), test_opponents=(),
        parse_opponents=parse_policies, d2=kl_d2_matrix if discrete else sw_d2_matrix,
        learner="dqn" if action_space.discrete else "ppo", train_run=_no_study,
        # the same env however its kwargs were written: one description (register compares them)
        simulator=replace(setup, env_kwargs=json.dumps(setup.kwargs, sort_keys=True)),
        title=setup.env_name, ego_role=setup.ego)


def register_parallel(setup: ParallelSetup) -> EnvDescription:
    """Describe the setup's env and register it (again: a no-op; another env under its name: refused)."""
    description = describe_parallel(setup)
    if description.name in env_names():
        held = env_spec(description.name)
        if held != description:
            raise ValueError(f"env {description.name!r} is registered already as another env; give this one "
                             f"another name (name)")
        return held
    return register(description)


class ScriptedOpponent:
    """An opponent of a PettingZoo env: its label (the policy's name) and its import path; the core makes
    its policy per episode."""

    def __init__(self, label: str, path: str):
        self.label, self.path = label, path
        self.target = resolve(path, "opponent")


def _labels(paths: tuple[str, ...]) -> list[str]:
    """Each policy's name, or its whole import path where two different paths share a name."""
    names = [p.partition(":")[2] for p in paths]
    return [n if len({q for q, m in zip(paths, names) if m == n}) == 1 else p for p, n in zip(paths, names)]


class ParallelSimulator:
    """The Simulation core of a PettingZoo ParallelEnv: the ego's actions come from the caller, the
    opponent's from the episode's opponent, the other agents' from their policies (``config``: the others
    spec of ``parse_others``).

    Each episode draws, from the core's own generator, the seed of ``env.reset`` and the seeds of the
    policy factories, so the same seed gives the same episodes given the same ego actions. An episode ends
    when the ego or the opponent is terminated or truncated, when the env has no agents left, or after
    ``episode_length`` steps."""

    def __init__(self, setup: ParallelSetup, spec: EnvDescription, opponents, seed: int, config):
        self.setup, self.spec = setup, spec
        paths = spec.parse_opponents(opponents)
        self.opponents = tuple(ScriptedOpponent(label, p) for label, p in zip(_labels(paths), paths))
        self._env = setup.make_env()
        agents = tuple(self._env.possible_agents)
        named, default = parse_others(config)
        rest = [a for a in agents if a not in (setup.ego, setup.opponent)]
        unknown = [a for a in named if a not in rest]
        if unknown:
            raise ValueError(f"others names {unknown[0]!r}, which is not another agent of {spec.name}; its "
                             f"agents besides the ego and the opponent: {', '.join(rest) or 'none'}")
        self._others: dict[str, Any] = {}
        for agent in rest:
            path = named.get(agent, default)
            if path is None:
                raise ValueError(f"agent {agent!r} of {spec.name} has no policy; name one with "
                                 f"others:={agent}=package.module:name (or one default for every other "
                                 f"agent: others:=package.module:name)")
            self._others[agent] = resolve(path, f"policy of agent {agent!r}")
        # a factory that cannot make its policy fails here, before any episode
        for agent, target, path in [(setup.opponent, o.target, o.path) for o in self.opponents] + [
                (a, t, named.get(a, default)) for a, t in self._others.items()]:
            if not callable(target):
                raise ValueError(f"{path!r} (for agent {agent!r}) is not callable; expected a policy "
                                 f"obs -> action or a factory")
            try:
                make_policy(target, 0, self._env.action_space(agent))
            except (TypeError, ValueError) as e:
                raise ValueError(f"{path!r} (for agent {agent!r}) cannot make its policy: {e}") from None
        self._rng = np.random.default_rng(seed)
        self._policies: dict[str, Callable] = {}
        self._obs: dict | None = None
        self._t = 0

    @property
    def episode_length(self) -> int:
        return self.spec.episode_length

    @property
    def dt(self) -> float:
        """The env's time step when it has one (mpe2: world.dt, 0.1 s), else 1 s per step."""
        unwrapped = getattr(self._env, "unwrapped", self._env)
        dt = getattr(unwrapped, "dt", None) or getattr(getattr(unwrapped, "world", None), "dt", None)
        return float(dt) if isinstance(dt, (int, float)) and dt > 0 else 1.0

    def _ego_obs(self, obs: dict) -> np.ndarray:
        return np.asarray(obs[self.setup.ego], dtype=np.float64).reshape(-1)

    def reset(self, opponent: ScriptedOpponent) -> tuple[np.ndarray, dict]:
        seeds = [int(x) for x in self._rng.integers(2**31, size=2 + len(self._others))]
        env = self._env
        self._policies = {self.setup.opponent: make_policy(opponent.target, seeds[1],
                                                           env.action_space(self.setup.opponent))}
        for (agent, target), s in zip(self._others.items(), seeds[2:]):
            self._policies[agent] = make_policy(target, s, env.action_space(agent))
        obs, _ = env.reset(seed=seeds[0])
        self._t = 0
        return self._ego_obs(obs), obs

    def _env_action(self, agent: str, action, who: str):
        """The action in the env's form; ValueError naming who gave what and what the space takes."""
        space = {self.setup.ego: self.spec.action_space,
                 self.setup.opponent: self.spec.opponent_action_space}.get(agent)
        gym_space = self._env.action_space(agent)
        if space is None:  # another agent: any space its policy and the env agree on
            value = np.asarray(action, dtype=gym_space.dtype) if gym_space.shape else action
            if not gym_space.contains(value):
                raise ValueError(f"{who} returned {action!r}, outside {gym_space}")
            return value
        if space.discrete:
            if isinstance(action, (bool, np.bool_)) or np.ndim(action) != 0 \
                    or float(action) != int(action) or not 0 <= int(action) < space.n:
                raise ValueError(f"{who} must be an integer action in 0..{space.n - 1}, got {action!r}")
            return int(action)
        value = np.asarray(action, dtype=np.float64).reshape(-1)
        low, high = space.bounds()
        if value.shape != low.shape or not np.all(np.isfinite(value)) \
                or np.any(value < low) or np.any(value > high):
            raise ValueError(f"{who} must be {space.size} finite values within {space.bounds_text()}, "
                             f"got {np.asarray(action).tolist()}")
        return value.astype(gym_space.dtype)

    def step(self, ego_action, opponent: ScriptedOpponent,
             obs: dict) -> tuple[np.ndarray, tuple, float, bool, dict]:
        ego, opp = self.setup.ego, self.setup.opponent
        env = self._env
        actions = {}
        for agent in env.agents:
            if agent == ego:
                actions[agent] = self._env_action(agent, ego_action, "ego action")
            else:
                who = f"opponent {opponent.label}" if agent == opp else f"the policy of agent {agent!r}"
                actions[agent] = self._env_action(agent, self._policies[agent](obs[agent]), who)
        obs_next, rewards, terminations, truncations, _ = env.step(actions)
        self._t += 1
        joint = [x for agent in (ego, opp)
                 for x in np.asarray(actions[agent], np.float64).reshape(-1).tolist()]
        if self.spec.action_space.discrete and self.spec.opponent_action_space.discrete:
            joint = [int(x) for x in joint]
        done = (any(terminations.get(a, False) or truncations.get(a, False) for a in (ego, opp))
                or not env.agents or self._t >= self.episode_length)
        return self._ego_obs(obs_next), tuple(joint), float(rewards.get(ego, 0.0)), bool(done), obs_next

    def close(self) -> None:
        self._env.close()


__all__ = ["MAX_OBS_VALUES", "ParallelSetup", "ParallelSimulator", "describe_parallel", "is_factory",
           "make_policy", "parse_others", "parse_policies", "register_parallel", "resolve"]
