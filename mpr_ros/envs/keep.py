"""Keep (paper Section "Keep", Appendix C): the ego keeps a ball near the origin, the opponent pulls it away.

Env card
--------
Agents
    ``keeper`` (the ego agent, learned) and ``puller`` (the opponent, scripted by a triple
    ``(angle, distance, force)``). Both act on one ball; neither has a body of its own.
Actions
    ``Box(-max_force, max_force, (2,))`` float32 for the keeper: the force (x, y) it applies to the ball,
    i.e. its magnitude and direction. An action outside the box is an error (the learner clips its
    Gaussian samples to the box first, as CleanRL does). The puller's action is its force (x, y) too,
    ``Box(-MAX_OPPONENT_FORCE, MAX_OPPONENT_FORCE, (2,))``; the scripted rule gives it.
Observations (float32, shape ``(OBS_DIM,) = (4,)``, labels ``EGO_OBS_LABELS``), the same for both agents
    ``[ball x, ball y, ball velocity x, ball velocity y]`` (paper: "coordinate and velocity of the ball").
Reward (keeper, per step, after the physics step)
    ``-||ball||``: minus the ball's distance to the origin (paper). The ParallelEnv gives the puller the
    negative; the scripted puller ignores it.
Episodes
    Start: ball uniform in ``[-spawn_range, spawn_range]^2`` ("initialised around the origin"), at rest.
    End: truncation after ``episode_length`` steps; no termination.
Physics (MPE's integrator, as in Push)
    position += velocity * dt, then velocity *= 1 - damping, then velocity += (keeper force + puller
    force) / mass * dt. No speed clamp: the damping bounds the speed (terminal speed = force * dt /
    (mass * damping) = 4 per unit of force, 0.4 per step).
The puller (paper: "pulls the ball towards the target with a force of *force*")
    target = distance * (cos angle, sin angle), angle in degrees; force vector =
    force * (target - ball) / max(||target - ball||, PULLER_REACH). Within PULLER_REACH of its target the
    pull fades linearly to zero, so the pull is defined (and zero) at the target. Without a keeper the
    light ball overshoots and ends circling the target (radius 0.4 at force 1), centred on it.

Choices (the paper gives no numbers), and why
    dt 0.1, damping 0.25: MPE's values, shared with Push.
    mass 0.1, a light ball: with MPE's mass 1 the task is trivial for a memoryless keeper. A stiff
    feedback law (force = -k x - c v, clipped) holds the ball near the origin whoever pulls, so there is
    nothing for an opponent model to add. With mass 0.1 a stiff law overshoots in discrete time, and the
    gap between the best feedback law and a keeper that knows the pull and cancels it is what modelling
    the opponent can win (both measured: docs/choices.md, bench/keep_baselines.py).
    episode_length 50: without a keeper any puller of the test range brings the ball to its target within
    a few steps, so each episode shows the opponent early; 50 steps leave most of the episode to act on
    what phi has read.
    max_force 2.0 per axis: stronger than the strongest test opponent (force < 1.7), so the ball can always
    be held at the origin (the task is never hopeless), but only by a keeper that pushes against the
    pull; doing nothing leaves the ball circling the puller's target (return about -distance * 50).
    spawn_range 0.1: "around the origin", small against the targets (0 to 2 away).
    PULLER_REACH 0.05: small against the targets' distances, so the pull is the paper's constant force
    almost everywhere.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

OBS_DIM = 4
ACTION_DIM = 2
EGO_OBS_LABELS = ("ball_x", "ball_y", "vel_x", "vel_y")
ACTION_LABELS = ("force_x", "force_y")
TRAIN_OPPONENTS = ((45.0, 1.0, 0.5), (170.0, 2.0, 1.0), (-90.0, 1.5, 0.7), (0.0, 1.0, 0.3))
"""The paper's training set of (angle deg, distance, force)."""
UNSEEN_OPPONENTS = ((-45.0, 1.0, 0.5), (90.0, 1.0, 0.4), (0.0, 1.0, 1.0))
"""The paper's three unseen opponents of the representation picture (Appendix, Keep)."""
TEST_ANGLE_RANGE = (-180.0, 180.0)
TEST_DISTANCE_RANGE = (0.0, 1.0)
TEST_FORCE_RANGE = (0.2, 1.7)
"""Test opponents: a new one per episode, each parameter uniform in its half-open range (paper)."""
ANGLE_RANGE = (-180.0, 180.0)
"""Angles are degrees in [-180, 180], as in the paper's triples."""
MAX_OPPONENT_FORCE = 2.0
"""The strongest pull a puller may have (above every training and test opponent)."""
PULLER_REACH = 0.05


@dataclass(frozen=True)
class KeepConfig:
    """Physics, action bound and episode length of Keep (docs/choices.md)."""

    episode_length: int = 50
    """Steps per episode before truncation."""
    dt: float = 0.1
    """Integration time step (MPE)."""
    damping: float = 0.25
    """Fraction of the ball's velocity lost each step (MPE)."""
    mass: float = 0.1
    """Ball mass (light, so that a memoryless feedback keeper cannot hold the ball; see the card)."""
    max_force: float = 2.0
    """Bound of each component of the keeper's force (Box action space)."""
    spawn_range: float = 0.1
    """The ball starts uniform in [-spawn_range, spawn_range]^2, at rest."""

    def __post_init__(self) -> None:
        if isinstance(self.episode_length, bool) or not isinstance(self.episode_length, (int, np.integer)) \
                or self.episode_length < 1:
            raise ValueError(f"episode_length must be an int >= 1, got {self.episode_length!r}")
        for name in ("dt", "mass", "max_force", "spawn_range"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if not (0.0 <= self.damping < 1.0):
            raise ValueError(f"damping must be in [0, 1), got {self.damping!r}")


@dataclass(frozen=True)
class Puller:
    """The rule-based opponent (angle in degrees, distance, force): it pulls the ball toward its target."""

    angle: float
    """Polar angle of the target from the x axis, degrees in [-180, 180]."""
    distance: float
    """Distance of the target from the origin, >= 0."""
    force: float
    """Magnitude of the pull, in [0, MAX_OPPONENT_FORCE]."""

    def __post_init__(self) -> None:
        for name in ("angle", "distance", "force"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
                    or not math.isfinite(value):
                raise ValueError(f"opponent {name} must be a finite number, got {value!r}")
        lo, hi = ANGLE_RANGE
        if not lo <= self.angle <= hi:
            raise ValueError(f"opponent angle must be degrees in [{lo:g}, {hi:g}], got {self.angle!r}")
        if self.distance < 0:
            raise ValueError(f"opponent distance must be >= 0, got {self.distance!r}")
        if not 0 <= self.force <= MAX_OPPONENT_FORCE:
            raise ValueError(f"opponent force must be in [0, {MAX_OPPONENT_FORCE:g}], got {self.force!r}")

    @classmethod
    def of(cls, triple) -> Puller:
        """A Puller from a Puller or an (angle, distance, force) sequence; ValueError names what is wrong."""
        if isinstance(triple, Puller):
            return triple
        try:
            values = tuple(triple)
        except TypeError:
            raise ValueError(f"an opponent is a triple (angle, distance, force), got {triple!r}") from None
        if len(values) != 3:
            raise ValueError(f"an opponent is a triple (angle, distance, force), got {len(values)} values: "
                             f"{triple!r}")
        return cls(*(float(v) if isinstance(v, (int, np.integer)) and not isinstance(v, bool) else v
                     for v in values))

    @property
    def triple(self) -> tuple[float, float, float]:
        return (float(self.angle), float(self.distance), float(self.force))

    @property
    def label(self) -> str:
        """Short name, e.g. "(45,1,0.5)"."""
        return f"({self.angle:g},{self.distance:g},{self.force:g})"

    def target(self) -> np.ndarray:
        rad = math.radians(self.angle)
        return np.array([self.distance * math.cos(rad), self.distance * math.sin(rad)])

    def act(self, ball_obs: np.ndarray) -> np.ndarray:
        """Forces (N, 2) float64 for observations (N, OBS_DIM)."""
        obs = np.asarray(ball_obs)
        return puller_force(obs, np.broadcast_to(self.triple, (len(obs), 3)))


_TRIPLE = re.compile(r"\(\s*([^(),]+),([^(),]+),([^(),]+)\)")


def parse_opponent_spec(text: str) -> tuple[tuple[float, float, float], ...]:
    """Opponent triples from a command line or a parameter: ``"(45,1,0.5),(0,1,0.3)"`` or
    ``"45,1,0.5;0,1,0.3"``. ValueError names the malformed part and what was expected."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"expected opponents as '(angle,distance,force),...' or 'angle,distance,force;...', "
                         f"got {text!r}")
    s = text.replace(" ", "")
    if "(" in s or ")" in s:
        parts = _TRIPLE.findall(s)
        rebuilt = ",".join(f"({a},{b},{c})" for a, b, c in parts)
        if rebuilt != s:
            raise ValueError(f"malformed opponent spec {text!r}: expected '(angle,distance,force),...' "
                             f"with three numbers in each pair of brackets")
    else:
        parts = [p.split(",") for p in s.split(";") if p]
    triples = []
    for part in parts:
        if len(part) != 3:
            raise ValueError(f"malformed opponent {','.join(part)!r} in {text!r}: expected three numbers "
                             f"angle,distance,force")
        try:
            values = tuple(float(x) for x in part)
        except ValueError:
            raise ValueError(f"malformed opponent {','.join(part)!r} in {text!r}: expected three numbers "
                             f"angle,distance,force") from None
        triples.append(Puller(*values).triple)
    if not triples:
        raise ValueError(f"opponent spec {text!r} names no opponent")
    return tuple(triples)


def check_opponents(triples) -> np.ndarray:
    """(N, 3) float64 array of validated (angle, distance, force) rows."""
    arr = np.asarray(triples, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"opponents must have shape (N, 3) of (angle, distance, force), "
                         f"got shape {arr.shape}")
    for row in arr:
        Puller(*row)
    return arr


def sample_test_opponents(n: int, rng: np.random.Generator) -> np.ndarray:
    """n random test opponents (N, 3): angle, distance and force uniform in the paper's test ranges."""
    return np.stack([rng.uniform(*TEST_ANGLE_RANGE, n), rng.uniform(*TEST_DISTANCE_RANGE, n),
                     rng.uniform(*TEST_FORCE_RANGE, n)], axis=1)


def puller_force(ball_obs: np.ndarray, opponents: np.ndarray) -> np.ndarray:
    """The scripted pull, vectorized: forces (N, 2) for observations (N, OBS_DIM) and triples (N, 3).

    Triples are not validated here (the hot loop); check_opponents does that once per batch of them.
    """
    obs = np.asarray(ball_obs, dtype=np.float64)
    if obs.ndim != 2 or obs.shape[1] != OBS_DIM:
        raise ValueError(f"observations must have shape (N, {OBS_DIM}), got shape {obs.shape}")
    opp = np.asarray(opponents, dtype=np.float64)
    if opp.shape != (obs.shape[0], 3):
        raise ValueError(f"opponents must have shape ({obs.shape[0]}, 3), got shape {opp.shape}")
    rad = np.radians(opp[:, 0])
    target = opp[:, 1:2] * np.stack([np.cos(rad), np.sin(rad)], axis=1)
    delta = target - obs[:, :2]
    dist = np.sqrt(np.sum(np.square(delta), axis=1, keepdims=True))
    return opp[:, 2:3] * delta / np.maximum(dist, PULLER_REACH)


def _as_forces(action: object, num_envs: int, bound: float, name: str) -> np.ndarray:
    arr = np.asarray(action)
    if arr.shape != (num_envs, ACTION_DIM):
        raise ValueError(f"{name} must have shape ({num_envs}, {ACTION_DIM}), got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise ValueError(f"{name} must be real numbers, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got NaN or inf")
    if num_envs and np.abs(arr).max() > bound:
        raise ValueError(f"{name} must lie in [-{bound:g}, {bound:g}] per axis, got values in "
                         f"[{arr.min():g}, {arr.max():g}]")
    return arr


class KeepBatch:
    """N Keep episodes stepped in lockstep with numpy; the training hot loop.

    State: ``pos`` and ``vel`` of shape (N, 2) (float64, writable, so a test may set a state after
    ``reset``); ``t`` is the number of steps taken in the current episode.
    """

    def __init__(self, num_envs: int, config: KeepConfig = KeepConfig(), seed: int | None = None) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        if not isinstance(config, KeepConfig):
            raise ValueError(f"config must be a KeepConfig, got {type(config).__name__}")
        self.num_envs = int(num_envs)
        self.config = config
        self.np_random = np.random.default_rng(seed)
        self.pos = np.zeros((self.num_envs, 2))
        self.vel = np.zeros((self.num_envs, 2))
        self.t = 0
        self._started = False

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start all N episodes; ``seed`` reseeds the generator first. Returns the observations (N, 4)."""
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        r = self.config.spawn_range
        self.pos = self.np_random.uniform(-r, r, size=(self.num_envs, 2))
        self.vel = np.zeros((self.num_envs, 2))
        self.t = 0
        self._started = True
        return self.observations()

    def observations(self) -> np.ndarray:
        """(N, OBS_DIM) float32: ball position and velocity (what both agents see)."""
        return np.concatenate([self.pos, self.vel], axis=1).astype(np.float32)

    def reward(self) -> np.ndarray:
        """Keeper reward (N,) float32: minus the ball's distance to the origin."""
        return (-np.sqrt(np.sum(np.square(self.pos), axis=1))).astype(np.float32)

    def step(self, ego_force: np.ndarray, opponent_force: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, bool]:
        """Advance all N episodes one step. Returns (observations, keeper reward, truncated)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self.t >= self.config.episode_length:
            raise RuntimeError(f"episode ended after {self.config.episode_length} steps; call reset()")
        c = self.config
        a = _as_forces(ego_force, self.num_envs, c.max_force, "ego_force")
        b = _as_forces(opponent_force, self.num_envs, MAX_OPPONENT_FORCE, "opponent_force")
        self.pos += self.vel * c.dt
        self.vel *= 1 - c.damping
        self.vel += (a + b) / c.mass * c.dt
        self.t += 1
        return self.observations(), self.reward(), self.t >= c.episode_length


class KeepParallelEnv(ParallelEnv):
    """PettingZoo ParallelEnv face of Keep, one episode, built on a KeepBatch of size 1.

    The puller is an agent of the env like the keeper: its action is a force, which the scripted rule
    (``Puller.act`` on its observation) or anyone else may give.
    """

    metadata = {"name": "keep_v0", "render_modes": []}

    def __init__(self, config: KeepConfig = KeepConfig(), render_mode: str | None = None) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (keep_v0 does not render), got {render_mode!r}")
        self.render_mode = render_mode
        self.config = config
        self.possible_agents = ["keeper", "puller"]
        self.agents: list[str] = []
        self._batch = KeepBatch(1, config)
        self._action_spaces = {
            "keeper": spaces.Box(-config.max_force, config.max_force, (ACTION_DIM,), np.float32),
            "puller": spaces.Box(-MAX_OPPONENT_FORCE, MAX_OPPONENT_FORCE, (ACTION_DIM,), np.float32),
        }
        self._observation_spaces = {a: spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
                                    for a in self.possible_agents}

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_spaces[agent]

    @property
    def batch(self) -> KeepBatch:
        """The underlying KeepBatch (for setting state in tests)."""
        return self._batch

    def _obs(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return {"keeper": obs[0], "puller": obs[0].copy()}

    def reset(self, seed: int | None = None, options: dict | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        obs = self._batch.reset(seed=seed)
        self.agents = self.possible_agents[:]
        return self._obs(obs), {a: {} for a in self.agents}

    def step(self, actions: dict[str, np.ndarray]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("episode over; call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions must hold one action per live agent; missing {missing}")
        obs, reward, truncated = self._batch.step(np.asarray(actions["keeper"])[None],
                                                  np.asarray(actions["puller"])[None])
        r = float(reward[0])
        agents = self.agents
        if truncated:
            self.agents = []
        return (self._obs(obs), {"keeper": r, "puller": -r}, {a: False for a in agents},
                {a: truncated for a in agents}, {a: {} for a in agents})
