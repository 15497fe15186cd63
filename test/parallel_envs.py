"""A small PettingZoo ParallelEnv of three agents whose spaces are chosen by name, for the wrapper's tests
(test/test_parallel_env.py names it by import path, test/parallel_envs:make_env, as a user would)."""
from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

SPACES = {
    "box": lambda: spaces.Box(-1.0, 1.0, (3,), np.float32),
    "discrete": lambda: spaces.Discrete(3),
    "discrete_start": lambda: spaces.Discrete(3, start=1),
    "box_per_dim": lambda: spaces.Box(np.array([-1.0, 0.0], np.float32), np.array([1.0, 2.0], np.float32)),
    "box_2d": lambda: spaces.Box(-1.0, 1.0, (2, 2), np.float32),
    "box_unbounded": lambda: spaces.Box(-np.inf, np.inf, (2,), np.float32),
    "small_image": lambda: spaces.Box(0, 255, (8, 8, 1), np.uint8),
    "image": lambda: spaces.Box(0, 255, (64, 64, 3), np.uint8),
    "dict": lambda: spaces.Dict({"x": spaces.Box(-1.0, 1.0, (2,), np.float32)}),
    "tuple": lambda: spaces.Tuple((spaces.Discrete(2), spaces.Discrete(3))),
    "multidiscrete": lambda: spaces.MultiDiscrete([2, 3]),
    "multibinary": lambda: spaces.MultiBinary(4),
    "text": lambda: spaces.Text(5),
    "graph": lambda: spaces.Graph(node_space=spaces.Box(-1.0, 1.0, (2,), np.float32), edge_space=None),
}


class SpacesEnv(ParallelEnv):
    """Agents a, b, c; a's observation and action spaces and b's action space are named by the
    arguments, the rest is a Box(-1, 1, (3,)) observation and Discrete(3) action. Observations are seeded
    noise; a's reward is its action's first value; every agent is terminated at step ``end_at`` (0: never)
    and truncated at ``max_cycles``."""

    metadata = {"name": "spaces_v0"}

    def __init__(self, obs="box", action="discrete", opponent_action="discrete", max_cycles=6, end_at=0,
                 max_steps_attr=True):
        self.possible_agents = ["a", "b", "c"]
        self._obs = {"a": SPACES[obs](), "b": SPACES["box"](), "c": SPACES["box"]()}
        self._act = {"a": SPACES[action](), "b": SPACES[opponent_action](), "c": SPACES["discrete"]()}
        if max_steps_attr:
            self.max_cycles = max_cycles
        self._limit, self.end_at = max_cycles, end_at
        self.agents = []

    def observation_space(self, agent):
        return self._obs[agent]

    def action_space(self, agent):
        return self._act[agent]

    def _observe(self):
        return {a: self._obs[a].sample() for a in self.agents}

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        self.t = 0
        for i, a in enumerate(self.possible_agents):
            self._obs[a].seed(None if seed is None else seed + i)
        return self._observe(), {a: {} for a in self.agents}

    def step(self, actions):
        self.t += 1
        first = np.asarray(actions["a"], dtype=np.float64).reshape(-1)
        rewards = {a: float(first[0]) if a == "a" else 0.0 for a in self.agents}
        terminated = bool(self.end_at) and self.t >= self.end_at
        truncated = self.t >= self._limit
        obs = self._observe()
        terms = {a: terminated for a in self.agents}
        truncs = {a: truncated for a in self.agents}
        infos = {a: {} for a in self.agents}
        if terminated or truncated:
            self.agents = []
        return obs, rewards, terms, truncs, infos


def make_env(**kwargs) -> SpacesEnv:
    return SpacesEnv(**kwargs)


def not_parallel(**kwargs):
    return object()


def first_action(obs):
    """A policy obs -> action for a Discrete(3) agent: always 1."""
    return 1


class NeedsGoal:
    """A policy factory that cannot be made from a seed and an action space alone."""

    def __init__(self, goal):
        self.goal = goal

    def __call__(self, obs):
        return 0
