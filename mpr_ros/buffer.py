"""The episode buffer B of Algorithm 1: whole observation histories with their opponent label.

phi needs whole histories and the RL update needs transitions; both come from the same stored
episodes, so the buffer holds fixed-length episodes (all episodes of an env have the same length)
as preallocated arrays and overwrites the oldest when full.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class EpisodeBatch:
    """Episodes as arrays: obs (B, T+1, obs_dim), actions, opponent_actions (B, T) for discrete actions or
    (B, T, action_dim) for continuous ones, rewards (B, T), labels (B,)."""

    obs: np.ndarray
    actions: np.ndarray
    opponent_actions: np.ndarray
    rewards: np.ndarray
    labels: np.ndarray
    told: np.ndarray | None = None
    """(B, T+1, C): what an oracle ego was told after each observation (mpr_ros.methods), None for the
    others."""


class EpisodeBuffer:
    """Ring buffer of at most ``capacity`` episodes of ``episode_length`` steps.

    Discrete actions are stored as int64 scalars per step (the defaults); continuous ones with
    ``action_shape=(action_dim,)`` and a float dtype. ``told_dim`` > 0 keeps an oracle's told vectors too:
    its Q-network trains on the vector it was told at each step.
    """

    def __init__(self, capacity: int, episode_length: int, obs_dim: int,
                 action_dtype=np.int64, opponent_action_dtype=np.int64,
                 action_shape: tuple[int, ...] = (), opponent_action_shape: tuple[int, ...] = (),
                 told_dim: int = 0):
        if capacity < 1 or episode_length < 1 or obs_dim < 1:
            raise ValueError(f"capacity, episode_length and obs_dim must be >= 1, got "
                             f"{capacity}, {episode_length}, {obs_dim}")
        self.capacity = capacity
        self.obs = np.zeros((capacity, episode_length + 1, obs_dim), np.float32)
        self.actions = np.zeros((capacity, episode_length, *action_shape), action_dtype)
        self.opponent_actions = np.zeros((capacity, episode_length, *opponent_action_shape),
                                         opponent_action_dtype)
        self.rewards = np.zeros((capacity, episode_length), np.float32)
        self.labels = np.zeros(capacity, np.int64)
        self.told = np.zeros((capacity, episode_length + 1, told_dim), np.float32) if told_dim else None
        self.size = 0
        self._next = 0

    def add(self, batch: EpisodeBatch) -> None:
        """Store B episodes, overwriting the oldest once the buffer is full."""
        n = len(batch.labels)
        if n > self.capacity:
            raise ValueError(f"cannot add {n} episodes to a buffer of capacity {self.capacity}")
        if batch.obs.shape[1:] != self.obs.shape[1:]:
            raise ValueError(f"episode observations must have shape (B, {self.obs.shape[1]}, "
                             f"{self.obs.shape[2]}), got {batch.obs.shape}")
        idx = (self._next + np.arange(n)) % self.capacity
        self.obs[idx] = batch.obs
        self.actions[idx] = batch.actions
        self.opponent_actions[idx] = batch.opponent_actions
        self.rewards[idx] = batch.rewards
        self.labels[idx] = batch.labels
        if self.told is not None:
            self.told[idx] = batch.told
        self._next = (self._next + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def get(self, idx: np.ndarray) -> EpisodeBatch:
        told = None if self.told is None else self.told[idx]
        return EpisodeBatch(self.obs[idx], self.actions[idx], self.opponent_actions[idx],
                            self.rewards[idx], self.labels[idx], told)

    def sample_indices(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """Uniformly sampled stored episodes (with replacement)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty episode buffer")
        return rng.integers(0, self.size, size=batch_size)

    def recent_indices(self) -> np.ndarray:
        """Indices of the stored episodes, oldest first."""
        start = self._next if self.size == self.capacity else 0
        return np.roll(np.arange(self.size), -start)
