"""Scripted policies for mpe2 simple_tag_v3 (one good agent, 3 adversaries, 2 obstacles: the defaults), for
discrete and continuous actions (``continuous_actions=True``), named by import path in the graph:

    simulator_bridge -p env:=pettingzoo -p factory:=mpe2.simple_tag_v3:parallel_env -p ego:=agent_0
      -p opponent:=adversary_0 -p opponents:=mpr_ros.envs.tag_opponents:Chase,mpr_ros.envs.tag_opponents:Guard
      -p others:=mpr_ros.envs.tag_opponents:Circle
    agent_node -p env:=pettingzoo ... -p policy:=mpr_ros.envs.tag_opponents:FleeEgo

Each is a factory (mpr_ros.envs.parallel): a class made per episode with the agent's action space
(gymnasium's, or the ego's mpr_ros.envs space in agent_node) and a seed. Each steers in a direction;
``action`` turns it into the env's action: mpe2's discrete actions are 0 none, 1 -x, 2 +x, 3 -y, 4 +y (the
axis of the larger component), its continuous ones the five values [none, -x, +x, -y, +y] in [0, 1] (mpe2
moves by u = (a2 - a1, a4 - a3)), here the unit direction split into its signed parts.

Observations (mpe2 simple_tag.py, Scenario.observation, full observability): an adversary sees
[self_vel (2), self_pos (2), 2 obstacles' relative positions (4), the other agents' relative positions
(adversaries first, the good agent last: 6), the good agent's velocity (2)] = 16 values; the good agent
[self_vel, self_pos, obstacles (4), the 3 adversaries' relative positions (6)] = 14.

Training opponents (``TRAIN``), four distinct behaviours: Chase runs at the good agent, Guard stands between
obstacle 0 and the good agent, Flee keeps away from it, RandomWalk heads in a random direction for 5 steps at
a time. Held out (``HELD_OUT``): Stalk, half Chase and half Guard (the sum of their unit directions), so it
should read as Chase or Guard. Circle (round the arena's centre) plays the other adversaries.
"""
from __future__ import annotations

import numpy as np

ADVERSARY_OBS = 16
GOOD_OBS = 14
NUM_ACTIONS = 5
MODULE = "mpr_ros.envs.tag_opponents"


def _layout(obs, size: int, who: str) -> np.ndarray:
    obs = np.asarray(obs, dtype=np.float64).reshape(-1)
    if obs.size != size:
        raise ValueError(f"{who} expects simple_tag_v3's default layout (1 good agent, 3 adversaries, 2 "
                         f"obstacles: {size} values), got {obs.size} values")
    return obs


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.hypot(v[0], v[1]))
    return v / n if n > 1e-9 else np.zeros(2)


def action(direction, action_space):
    """mpe2's action steering along ``direction`` (none for a zero direction), for a Discrete space
    (gymnasium's or mpr_ros.envs', both with n) or a Box of 5 values."""
    d = _unit(np.asarray(direction, dtype=np.float64))
    if hasattr(action_space, "n"):
        if not d.any():
            return 0
        if abs(d[0]) >= abs(d[1]):
            return 2 if d[0] > 0 else 1
        return 4 if d[1] > 0 else 3
    size = action_space.shape[0] if hasattr(action_space, "shape") else action_space.size
    if size != NUM_ACTIONS:
        raise ValueError(f"simple_tag_v3's continuous actions have {NUM_ACTIONS} values, the space has "
                         f"{size}")
    return [0.0, max(-d[0], 0.0), max(d[0], 0.0), max(-d[1], 0.0), max(d[1], 0.0)]


class _Adversary:
    """An adversary's policy: ``direction(obs)`` in the arena's frame, turned into the env's action."""

    def __init__(self, action_space, seed: int = 0):
        self.action_space = action_space
        self.rng = np.random.default_rng(seed)

    def direction(self, self_pos, good_rel, good_vel, obstacle0_rel) -> np.ndarray:
        raise NotImplementedError

    def __call__(self, obs):
        o = _layout(obs, ADVERSARY_OBS, type(self).__name__)
        return action(self.direction(o[2:4], o[12:14], o[14:16], o[4:6]), self.action_space)


class Chase(_Adversary):
    """Straight at the good agent."""

    def direction(self, self_pos, good_rel, good_vel, obstacle0_rel):
        return good_rel


class Guard(_Adversary):
    """To the point 0.35 from obstacle 0 towards the good agent, and stays there (a goalkeeper of the
    obstacle)."""

    def direction(self, self_pos, good_rel, good_vel, obstacle0_rel):
        post = obstacle0_rel + 0.35 * _unit(good_rel - obstacle0_rel)
        return post if np.hypot(*post) > 0.05 else np.zeros(2)


class Flee(_Adversary):
    """Away from the good agent, turned back towards the centre near the arena's edge."""

    def direction(self, self_pos, good_rel, good_vel, obstacle0_rel):
        away = -_unit(good_rel)
        edge = max(0.0, float(np.hypot(*self_pos)) - 0.7)
        return away - 4.0 * edge * _unit(self_pos)


class RandomWalk(_Adversary):
    """A random direction (from its seed) held for 5 steps at a time."""

    HOLD = 5

    def __init__(self, action_space, seed: int = 0):
        super().__init__(action_space, seed)
        self.t, self.heading = 0, np.zeros(2)

    def direction(self, self_pos, good_rel, good_vel, obstacle0_rel):
        if self.t % self.HOLD == 0:
            angle = self.rng.uniform(-np.pi, np.pi)
            self.heading = np.array([np.cos(angle), np.sin(angle)])
        self.t += 1
        return self.heading


class Circle(_Adversary):
    """Counter-clockwise round the arena's centre at radius 0.6."""

    def direction(self, self_pos, good_rel, good_vel, obstacle0_rel):
        r = float(np.hypot(*self_pos))
        tangent = np.array([-self_pos[1], self_pos[0]]) / max(r, 1e-9)
        return tangent + 2.0 * (0.6 - r) * _unit(self_pos)


class Stalk(_Adversary):
    """Half Chase, half Guard: the sum of their unit directions (held out from training)."""

    def direction(self, self_pos, good_rel, good_vel, obstacle0_rel):
        args = (self_pos, good_rel, good_vel, obstacle0_rel)
        return _unit(Chase.direction(self, *args)) + _unit(Guard.direction(self, *args))


class FleeEgo:
    """The good agent (agent_0) as the graph's scripted ego: away from the adversaries, each weighed by
    1 / distance^2, and back from the arena's edge (mpe2 penalises leaving [-0.9, 0.9]). Called as
    agent_node's policy (obs, z); z is not used."""

    def __init__(self, action_space):
        self.action_space = action_space

    def __call__(self, obs, z=None):
        o = _layout(obs, GOOD_OBS, "FleeEgo")
        pos = o[2:4]
        push = np.zeros(2)
        for rel in o[8:14].reshape(3, 2):
            push -= rel / max(float(rel @ rel), 1e-3) ** 1.5
        for axis in range(2):
            if abs(pos[axis]) > 0.6:
                push[axis] -= np.sign(pos[axis]) * 10.0 * (abs(pos[axis]) - 0.6)
        return action(push, self.action_space)


TRAIN = tuple(f"{MODULE}:{name}" for name in ("Chase", "Guard", "Flee", "RandomWalk"))
"""The training opponents' import paths."""
HELD_OUT = f"{MODULE}:Stalk"
"""The held-out opponent's import path."""
OTHERS = f"{MODULE}:Circle"
"""The policy of the other adversaries (adversary_1, adversary_2) in the docs' commands."""
