"""Push (paper Section "Push", Appendix B): an attacker tries to touch a target that a defender guards.

Env card
--------
Agents
    ``attacker`` (the ego agent, learned) and ``defender`` (the opponent, scripted by threshold ``d``).
    One landmark, the target, fixed at ``PushConfig.target`` (the origin); it does not collide.
Actions
    ``Discrete(NUM_ACTIONS)`` per agent, as in MPE/mpe2 discrete actions: 0 no force, 1 -x, 2 +x, 3 -y, 4 +y.
    The force has magnitude ``accel`` (mpe2's "sensitivity", 5.0 when ``accel`` is None), so the
    acceleration is ``accel / mass``.
Observations (float32)
    attacker, shape ``(OBS_DIM,) = (6,)``, labels ``EGO_OBS_LABELS``:
    ``[target - attacker (2), defender - attacker (2), attacker velocity (2)]``. The defender's velocity is
    hidden, which makes Push partially observable (Appendix B).
    defender, shape ``(DEFENDER_OBS_DIM,) = (6,)``, labels ``DEFENDER_OBS_LABELS``:
    ``[attacker - target (2), defender - target (2), defender velocity (2)]``: exactly what the rule needs.
Reward (attacker, per step, after the physics step as in mpe2)
    ``-||attacker - target|| + touch_reward * [dist < attacker_size + landmark_size]
    - collision_penalty * [||attacker - defender|| < attacker_size + defender_size]``.
    The ParallelEnv gives the defender the negative (zero-sum); the scripted defender ignores it.
Episodes
    Start: the attacker uniform in ``[-spawn_range, spawn_range]^2`` (MPE's [-1, 1]^2); the defender on the
    target it guards (``defender_start="target"``; ``"uniform"`` starts it like the attacker, as MPE does);
    velocities zero.
    End: truncation after ``episode_length`` steps (MPE's ``max_cycles=25``); no termination.
Physics
    mpe2 ``World.step`` (mpe2/_mpe_utils/core.py) operation for operation, so that
    ``PushConfig.mpe_simple_push()`` reproduces ``simple_push_v3`` to rounding: position += old velocity * dt,
    then velocity *= 1 - damping, then velocity += force / mass * dt, then clamp speed to max_speed.
    Contact force between the two agents:
    ``contact_force * delta / dist * k * logaddexp(0, -(dist - dist_min) / k)`` with ``k = contact_margin``,
    applied every step (it is tiny but not zero when apart, as in mpe2).

Choices (the paper gives no numbers; values in the spirit of MPE simple_tag)
    attacker: size 0.05, mass 1, accel 4, max_speed 1.3 (simple_tag's good agent). Terminal speed with
    damping 0.25 is accel / mass * dt / damping = 1.6, so the clamp at 1.3 binds.
    defender: size 0.1, mass 2, accel 3, max_speed 1.0 ("larger and heavier, smaller acceleration and
    maximum velocity"). Its terminal speed is 0.6, so its clamp binds only after a push.
    landmark size 0.05 (MPE default), touch +2, collision -2 (Appendix B).
    Coincident agent centres: mpe2 divides by zero (NaN); we apply no contact force there, since the
    push direction is undefined. With continuous random starts this never happens in practice.
    The defender rule picks the axis with the larger displacement (ties go to x) and idles within
    ``DEFENDER_EPS`` of its goal, so it does not dither on top of the target.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

OBS_DIM = 6
DEFENDER_OBS_DIM = 6
NUM_ACTIONS = 5
EGO_OBS_LABELS = ("target_dx", "target_dy", "defender_dx", "defender_dy", "vel_x", "vel_y")
DEFENDER_OBS_LABELS = ("attacker_x", "attacker_y", "self_x", "self_y", "vel_x", "vel_y")
ACTION_LABELS = ("none", "-x", "+x", "-y", "+y")
TRAIN_THRESHOLDS = (0.1, 0.3, 0.75, 1.0)
TEST_THRESHOLD = 0.5
MPE_SENSITIVITY = 5.0
DEFENDER_EPS = 1e-2
DEFENDER_STARTS = ("target", "uniform")

ATTACKER, DEFENDER = 0, 1
# Row a is the unit force of discrete action a, in mpe2's order.
ACTION_DIRECTIONS = np.array([[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])


@dataclass(frozen=True)
class PushConfig:
    """Physics, rewards and episode length of Push; defaults are the paper's Push."""

    episode_length: int = 25
    """Steps per episode before truncation (MPE max_cycles default)."""
    dt: float = 0.1
    """Integration time step (mpe2 World.dt)."""
    damping: float = 0.25
    """Fraction of velocity lost each step (mpe2 World.damping)."""
    contact_force: float = 1e2
    """Stiffness of the soft contact between the agents (mpe2 World.contact_force)."""
    contact_margin: float = 1e-3
    """Softness k of the logaddexp penetration (mpe2 World.contact_margin)."""
    attacker_size: float = 0.05
    """Attacker radius."""
    attacker_mass: float = 1.0
    """Attacker mass."""
    attacker_accel: float | None = 4.0
    """Attacker force magnitude per action; None means mpe2's sensitivity 5.0."""
    attacker_max_speed: float | None = 1.3
    """Attacker speed clamp; None means unclamped."""
    defender_size: float = 0.1
    """Defender radius (larger than the attacker's)."""
    defender_mass: float = 2.0
    """Defender mass (heavier than the attacker)."""
    defender_accel: float | None = 3.0
    """Defender force magnitude per action; None means mpe2's sensitivity 5.0."""
    defender_max_speed: float | None = 1.0
    """Defender speed clamp; None means unclamped."""
    landmark_size: float = 0.05
    """Target radius, used only for the touch test (the target does not collide)."""
    target: tuple[float, float] = (0.0, 0.0)
    """Fixed target position."""
    spawn_range: float = 1.0
    """The attacker (and a "uniform" defender) starts uniform in [-spawn_range, spawn_range]^2."""
    defender_start: str = "target"
    """Where the defender starts: "target" (on the target it guards) or "uniform" (like the attacker, MPE's
    spawn). Started on the target, a defender of threshold d stays there until the attacker comes within d,
    so its joint-action table depends on d; started uniformly, every defender first walks to the target
    whatever its d, and the tables hardly differ (the measured d2 of both: docs/choices.md)."""
    touch_reward: float = 2.0
    """Attacker bonus per step while touching the target."""
    collision_penalty: float = 2.0
    """Attacker penalty per step while colliding with the defender."""

    def __post_init__(self) -> None:
        if isinstance(self.episode_length, bool) or not isinstance(self.episode_length, (int, np.integer)) \
                or self.episode_length < 1:
            raise ValueError(f"episode_length must be an int >= 1, got {self.episode_length!r}")
        positive = ("dt", "contact_force", "contact_margin", "attacker_size", "attacker_mass",
                    "defender_size", "defender_mass", "landmark_size", "spawn_range")
        for name in positive:
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        for name in ("attacker_accel", "attacker_max_speed", "defender_accel", "defender_max_speed"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be None or finite and > 0, got {value!r}")
        if not (0.0 <= self.damping < 1.0):
            raise ValueError(f"damping must be in [0, 1), got {self.damping!r}")
        if len(self.target) != 2 or not np.all(np.isfinite(self.target)):
            raise ValueError(f"target must be two finite numbers, got {self.target!r}")
        if self.defender_start not in DEFENDER_STARTS:
            raise ValueError(f"defender_start must be one of {DEFENDER_STARTS}, got {self.defender_start!r}")
        for name in ("touch_reward", "collision_penalty"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")

    @classmethod
    def mpe_simple_push(cls) -> PushConfig:
        """mpe2 simple_push_v3's settings: the paper's modifications switched off.

        Both agents are MPE default entities (size 0.05, mass 1, accel None, no max speed); the reward
        is the bare -distance that mpe2 gives agent_0 (its goal landmark placed at our target).
        """
        return cls(attacker_size=0.05, attacker_mass=1.0, attacker_accel=None, attacker_max_speed=None,
                   defender_size=0.05, defender_mass=1.0, defender_accel=None, defender_max_speed=None,
                   landmark_size=0.05, touch_reward=0.0, collision_penalty=0.0, defender_start="uniform")


def _as_actions(action: object, num_envs: int, name: str) -> np.ndarray:
    arr = np.asarray(action)
    if arr.shape != (num_envs,):
        raise ValueError(f"{name} must have shape ({num_envs},), got shape {arr.shape}")
    if arr.dtype.kind not in "iu":
        raise ValueError(f"{name} must be integers in 0..{NUM_ACTIONS - 1}, got dtype {arr.dtype}")
    if num_envs and not ((arr >= 0) & (arr < NUM_ACTIONS)).all():
        raise ValueError(f"{name} must be in 0..{NUM_ACTIONS - 1}, got values in [{arr.min()}, {arr.max()}]")
    return arr


class PushBatch:
    """N Push episodes stepped in lockstep with numpy; the training hot loop.

    State: ``pos`` and ``vel`` of shape (N, 2, 2), index 0 attacker, 1 defender (float64, writable, so a
    test may set a state after ``reset``); ``t`` is the number of steps taken in the current episode.
    """

    def __init__(self, num_envs: int, config: PushConfig = PushConfig(), seed: int | None = None) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        if not isinstance(config, PushConfig):
            raise ValueError(f"config must be a PushConfig, got {type(config).__name__}")
        self.num_envs = int(num_envs)
        self.config = config
        self.np_random = np.random.default_rng(seed)
        self.pos = np.zeros((self.num_envs, 2, 2))
        self.vel = np.zeros((self.num_envs, 2, 2))
        self.t = 0
        self._started = False
        c = config
        self._target = np.asarray(c.target, dtype=np.float64)
        self._mass = np.array([[c.attacker_mass], [c.defender_mass]])
        sens = [MPE_SENSITIVITY if a is None else a for a in (c.attacker_accel, c.defender_accel)]
        self._force_table = np.stack([ACTION_DIRECTIONS * s for s in sens])  # (agent, action, xy)
        max_speeds = (c.attacker_max_speed, c.defender_max_speed)
        self._max_speed = np.array([np.inf if s is None else s for s in max_speeds])
        self._dist_min = c.attacker_size + c.defender_size
        self._touch_dist = c.attacker_size + c.landmark_size

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Start all N episodes; ``seed`` reseeds the generator first. Returns (ego_obs, defender_obs)."""
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        r = self.config.spawn_range
        # both drawn either way, so the attacker's starts do not depend on defender_start
        self.pos = self.np_random.uniform(-r, r, size=(self.num_envs, 2, 2))
        if self.config.defender_start == "target":
            self.pos[:, DEFENDER] = self._target
        self.vel = np.zeros((self.num_envs, 2, 2))
        self.t = 0
        self._started = True
        return self.observations()

    def observations(self) -> tuple[np.ndarray, np.ndarray]:
        """(ego_obs (N, OBS_DIM), defender_obs (N, DEFENDER_OBS_DIM)) float32 for the current state."""
        att, dfd = self.pos[:, ATTACKER], self.pos[:, DEFENDER]
        ego = np.concatenate([self._target - att, dfd - att, self.vel[:, ATTACKER]], axis=1)
        opp = np.concatenate([att - self._target, dfd - self._target, self.vel[:, DEFENDER]], axis=1)
        return ego.astype(np.float32), opp.astype(np.float32)

    def attacker_reward(self) -> np.ndarray:
        """Attacker reward (N,) float32 for the current state."""
        c = self.config
        to_target = np.sqrt(np.sum(np.square(self.pos[:, ATTACKER] - self._target), axis=1))
        apart = np.sqrt(np.sum(np.square(self.pos[:, ATTACKER] - self.pos[:, DEFENDER]), axis=1))
        reward = -to_target + c.touch_reward * (to_target < self._touch_dist) \
            - c.collision_penalty * (apart < self._dist_min)
        return reward.astype(np.float32)

    def step(self, ego_action: np.ndarray, defender_action: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Advance all N episodes one step. Returns (ego_obs, defender_obs, attacker reward, truncated)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self.t >= self.config.episode_length:
            raise RuntimeError(f"episode ended after {self.config.episode_length} steps; call reset()")
        a = _as_actions(ego_action, self.num_envs, "ego_action")
        b = _as_actions(defender_action, self.num_envs, "defender_action")
        c = self.config
        force = np.stack([self._force_table[ATTACKER, a], self._force_table[DEFENDER, b]], axis=1)

        # Same expression order as mpe2 get_collision_force, so results agree to rounding.
        delta = self.pos[:, ATTACKER] - self.pos[:, DEFENDER]
        dist = np.sqrt(np.sum(np.square(delta), axis=1))
        k = c.contact_margin
        penetration = np.logaddexp(0, -(dist - self._dist_min) / k) * k
        safe_dist = np.where(dist > 0, dist, 1.0)[:, None]
        contact = c.contact_force * delta / safe_dist * penetration[:, None]
        force[:, ATTACKER] += contact
        force[:, DEFENDER] -= contact

        self.pos += self.vel * c.dt
        self.vel = self.vel * (1 - c.damping)
        self.vel += (force / self._mass) * c.dt
        speed = np.sqrt(np.square(self.vel[..., 0]) + np.square(self.vel[..., 1]))
        over = speed > self._max_speed
        if over.any():
            limit = np.broadcast_to(self._max_speed, over.shape)[over]
            self.vel[over] = self.vel[over] / speed[over][:, None] * limit[:, None]

        self.t += 1
        ego_obs, opp_obs = self.observations()
        return ego_obs, opp_obs, self.attacker_reward(), self.t >= c.episode_length


def _check_threshold(d: object) -> np.ndarray | np.float64:
    if type(d) is float and math.isfinite(d) and d >= 0:  # a Defender's own d, checked every step
        return np.float64(d)
    arr = np.asarray(d, dtype=np.float64)
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"defender threshold d must be finite and >= 0, got {d!r}")
    return arr


def defender_action(defender_obs: np.ndarray, d: np.ndarray | float) -> np.ndarray:
    """The paper's rule-based defender, vectorized: int64 actions (N,) for defender_obs (N, 6).

    If the attacker is farther than ``d`` from the target the defender heads for the target, otherwise for
    the attacker. The action is the unit direction best aligned with that displacement (larger absolute
    component, ties to x); 0 when the displacement is shorter than ``DEFENDER_EPS``.
    """
    obs = np.asarray(defender_obs)
    if obs.ndim != 2 or obs.shape[1] != DEFENDER_OBS_DIM:
        raise ValueError(f"defender_obs must have shape (N, {DEFENDER_OBS_DIM}), got shape {obs.shape}")
    thr = _check_threshold(d)
    if thr.ndim > 1 or (thr.ndim == 1 and thr.shape[0] != obs.shape[0]):
        raise ValueError(f"d must be a scalar or shape ({obs.shape[0]},), got shape {thr.shape}")
    attacker, own = obs[:, 0:2], obs[:, 2:4]
    far = np.sqrt(np.sum(np.square(attacker), axis=1)) > thr
    goal = np.where(far[:, None], -own, attacker - own)
    use_x = np.abs(goal[:, 0]) >= np.abs(goal[:, 1])
    act = np.where(use_x, np.where(goal[:, 0] > 0, 2, 1), np.where(goal[:, 1] > 0, 4, 3))
    idle = np.sqrt(np.sum(np.square(goal), axis=1)) < DEFENDER_EPS
    return np.where(idle, 0, act).astype(np.int64)


@dataclass(frozen=True)
class Defender:
    """A scripted defender with threshold ``d`` (the policy parameter the paper varies)."""

    d: float
    """Attacker-to-target distance below which the defender chases the attacker."""

    def __post_init__(self) -> None:
        if isinstance(self.d, bool) or not isinstance(self.d, (int, float, np.floating, np.integer)):
            raise ValueError(f"defender threshold d must be a number, got {self.d!r}")
        _check_threshold(self.d)

    @property
    def label(self) -> str:
        """Short name, e.g. "d=0.5"."""
        return f"d={self.d:g}"

    def act(self, defender_obs: np.ndarray) -> np.ndarray:
        """Actions (N,) int64 for defender_obs (N, 6)."""
        return defender_action(defender_obs, self.d)


class PushParallelEnv(ParallelEnv):
    """PettingZoo ParallelEnv face of Push, one episode, built on a PushBatch of size 1."""

    metadata = {"name": "push_v0", "render_modes": []}

    def __init__(self, config: PushConfig = PushConfig(), render_mode: str | None = None) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (push_v0 does not render), got {render_mode!r}")
        self.render_mode = render_mode
        self.config = config
        self.possible_agents = ["attacker", "defender"]
        self.agents: list[str] = []
        self._batch = PushBatch(1, config)
        self._action_spaces = {a: spaces.Discrete(NUM_ACTIONS) for a in self.possible_agents}
        self._observation_spaces = {
            "attacker": spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32),
            "defender": spaces.Box(-np.inf, np.inf, (DEFENDER_OBS_DIM,), np.float32),
        }

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._action_spaces[agent]

    @property
    def batch(self) -> PushBatch:
        """The underlying PushBatch (for setting state in tests)."""
        return self._batch

    def _obs(self, ego: np.ndarray, opp: np.ndarray) -> dict[str, np.ndarray]:
        return {"attacker": ego[0], "defender": opp[0]}

    def reset(self, seed: int | None = None, options: dict | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        ego, opp = self._batch.reset(seed=seed)
        self.agents = self.possible_agents[:]
        return self._obs(ego, opp), {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise RuntimeError("episode over; call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions must hold one action per live agent; missing {missing}")
        ego, opp, reward, truncated = self._batch.step(
            np.asarray([actions["attacker"]]), np.asarray([actions["defender"]]))
        r = float(reward[0])
        agents = self.agents
        if truncated:
            self.agents = []
        return (self._obs(ego, opp), {"attacker": r, "defender": -r}, {a: False for a in agents},
                {a: truncated for a in agents}, {a: {} for a in agents})
