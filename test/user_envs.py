"""A user's own PettingZoo env and its policies, outside mpr_ros (test_user_env.py names them by import path,
``user_envs:make_corridor``, as a user would with their own module on PYTHONPATH).

Corridor: two agents on a line of positions -3..3, ``ego`` and ``rival``; each moves left, stays or moves
right (Discrete(3)). The ego sees [t / max_cycles, its position, the rival's position, the rival's last move
one-hot (3)]; the rival sees the same from its side. The ego is rewarded for standing where the rival is.
"""
from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

LIMIT = 3


class Corridor(ParallelEnv):
    metadata = {"name": "corridor_v0"}

    def __init__(self, max_cycles: int = 8):
        self.possible_agents = ["ego", "rival"]
        self.max_cycles = max_cycles
        self.agents = []
        self._obs_space = {a: spaces.Box(-float(LIMIT), float(LIMIT), (6,), np.float32)
                           for a in self.possible_agents}
        self._act_space = {a: spaces.Discrete(3) for a in self.possible_agents}

    def observation_space(self, agent):
        return self._obs_space[agent]

    def action_space(self, agent):
        return self._act_space[agent]

    def _observe(self) -> dict:
        onehot = np.eye(3, dtype=np.float32)
        pos = self.pos
        return {"ego": np.concatenate([[self.t / self.max_cycles, pos[0], pos[1]], onehot[self.last[1]]]),
                "rival": np.concatenate([[self.t / self.max_cycles, pos[1], pos[0]], onehot[self.last[0]]])
                } if self.agents else {}

    def reset(self, seed=None, options=None):
        rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self.t = 0
        self.pos = rng.integers(-1, 2, size=2).astype(np.float32)
        self.last = [1, 1]
        obs = {a: o.astype(np.float32) for a, o in self._observe().items()}
        return obs, {a: {} for a in self.agents}

    def step(self, actions):
        self.t += 1
        moves = [int(actions["ego"]), int(actions["rival"])]
        self.pos = np.clip(self.pos + np.asarray(moves, np.float32) - 1, -LIMIT, LIMIT)
        self.last = moves
        rewards = {"ego": float(self.pos[0] == self.pos[1]), "rival": 0.0}
        done = self.t >= self.max_cycles
        obs = {a: o.astype(np.float32) for a, o in self._observe().items()}
        terms = {a: False for a in self.agents}
        truncs = {a: done for a in self.agents}
        infos = {a: {} for a in self.agents}
        if done:
            self.agents = []
        return obs, rewards, terms, truncs, infos


def make_corridor(**kwargs) -> Corridor:
    return Corridor(**kwargs)


def left(obs):
    return 0


def stay(obs):
    return 1


def right(obs):
    return 2


class RandomEgo:
    """The sampling ego: a uniformly random move, from the seed it is made with each episode."""

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs, z=None):
        return int(self.rng.integers(3))
